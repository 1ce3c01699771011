"""Outputs are atomic and never replace what btfcl did not write."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from btfcl import Btf, DirectionSet
from btfcl.core.atomic import OutputError, atomic_output
from btfcl.core.errors import BtfclError, FormatError
from btfcl.io import describe_format, open_btf, save_btf
from btfcl.output import textures as textures_module
from btfcl.output.model import (
    ModelOutput,
    TextureSet,
    read_manifest,
    read_map,
    read_textures,
    write_model,
)
from btfcl.output.textures import SlotLayout
from btfcl.synth.render import synthesize
from tests.conftest import random_btf


def test_existing_foreign_folders_and_mismatched_kinds_are_refused(rng, tmp_path):
    btf = random_btf(rng)
    project = tmp_path / "project"
    (project / "src").mkdir(parents=True)
    (project / "src" / "main.c").write_text("int main;")
    for name in ("project", "project.zarr"):
        if name.endswith(".zarr"):
            project.rename(tmp_path / name)
            project = tmp_path / name
        with pytest.raises(OutputError, match="exists and is not a btfcl output"):
            save_btf(btf, project)
    assert (project / "src" / "main.c").read_text() == "int main;"
    (tmp_path / "file.zarr").write_text("not a folder")
    with pytest.raises(OutputError, match="is an existing file; a folder is written there"):
        save_btf(btf, tmp_path / "file.zarr")
    (tmp_path / "folder.npz").mkdir()
    with pytest.raises(OutputError, match="is an existing folder; choose a file name"):
        save_btf(btf, tmp_path / "folder.npz")
    with pytest.raises(OutputError, match="is not a file or folder name"):
        save_btf(btf, Path(""))
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert leftovers == []


def test_btfcl_outputs_are_replaced(rng, tmp_path):
    for name in ("m.zarr", "m_exr", "m.npz"):
        save_btf(random_btf(rng), tmp_path / name)
        second = random_btf(rng)
        save_btf(second, tmp_path / name)
        np.testing.assert_array_equal(open_btf(tmp_path / name).to_array(), second.to_array())


def test_write_errors_name_the_target(rng, tmp_path):
    (tmp_path / "blocker").write_text("a file where a folder is expected")
    with pytest.raises(OutputError, match="blocker is not a folder"):
        save_btf(random_btf(rng), tmp_path / "blocker" / "x.npz")
    with pytest.raises(OutputError, match=r"cannot write .*out.bin \(No such file"), \
            atomic_output(tmp_path / "out.bin") as temporary:
        open(temporary.parent / "missing" / "x", "w")


def _signal_once(process: subprocess.Popen, ready, what: str,
                 number: int = signal.SIGTERM) -> None:
    """Signal ``number`` to ``process`` once ``ready()`` holds (``what`` it waits for),
    within 120 s and before the process ends of itself."""
    deadline = time.monotonic() + 120
    while not ready() and process.poll() is None:
        if time.monotonic() > deadline:
            process.kill()
            pytest.fail(f"no {what} within 120 s")
        time.sleep(0.01)
    assert process.poll() is None, f"the process ended before {what}"
    process.send_signal(number)


def test_sigterm_removes_partial_output(tmp_path):
    target = tmp_path / "big.npz"
    process = subprocess.Popen([sys.executable, "-m", "btfcl.cli", "-q", "synth", "stone",
                                "-o", str(target), "--size", "96"], cwd=tmp_path)
    # the signal comes while the output is half-written: once its partial file appears
    # (the data are synthesised first, seconds whatever the machine's speed)
    _signal_once(process, lambda: any(tmp_path.iterdir()), "partial output")
    assert process.wait(timeout=60) == 128 + signal.SIGTERM
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("number", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_during_a_fit_ends_it_cleanly(tmp_path, number):
    """SIGTERM or Ctrl-C while the kernels of a fit run: the command ends with 128 + the
    signal and no output, not with an abort of the OpenCL runtime's threads at exit."""
    save_btf(synthesize("stone", 48, seed=1), tmp_path / "stone.npz")    # ~11 CPU s of RF
    process = subprocess.Popen([sys.executable, "-m", "btfcl.cli", "-q", "fit", "stone.npz",
                                "--model", "rf", "-o", "out"], cwd=tmp_path,
                               stderr=subprocess.PIPE, text=True)
    # once the fit has run a while past its imports
    _signal_once(process, lambda: _cpu_seconds(process.pid) >= 3.0, "3 CPU seconds of fitting",
                 number)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 128 + number, stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stone.npz"]


def _cpu_seconds(pid: int) -> float:
    """User and system CPU seconds of process ``pid`` (Linux /proc), 0 once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_damaged_stores_give_format_errors(rng, tmp_path):
    btf = random_btf(rng, 2, 3, 40, 40)
    save_btf(btf, tmp_path / "s.zarr")
    chunks = sorted(p for p in (tmp_path / "s.zarr" / "data").rglob("*") if p.is_file()
                    and p.name != "zarr.json")
    chunks[0].write_bytes(chunks[0].read_bytes()[:10])
    with pytest.raises(FormatError, match="s.zarr: cannot read texels rows"):
        open_btf(tmp_path / "s.zarr").to_array()
    save_btf(btf, tmp_path / "t.zarr")
    next(p for p in (tmp_path / "t.zarr" / "data").rglob("*")
         if p.is_file() and p.name != "zarr.json").unlink()
    with pytest.raises(FormatError, match="is missing \\(an interrupted or damaged store\\)"):
        open_btf(tmp_path / "t.zarr").to_array()
    (tmp_path / "u.zarr").mkdir()
    with pytest.raises(FormatError, match="without zarr.json"):
        describe_format(tmp_path / "u.zarr")


def test_half_npz_and_collinear_direction_sets_round_trip(rng, tmp_path):
    btf = random_btf(rng)
    save_btf(btf, tmp_path / "h.npz", half=True)
    np.testing.assert_allclose(open_btf(tmp_path / "h.npz").to_array(), btf.to_array(), atol=1e-6,
                               rtol=1e-3)
    in_a_plane = DirectionSet([10.0, 30.0, 50.0], [0.0, 0.0, 0.0], "sweep")
    data = rng.uniform(0, 1, (len(btf.views), 3, 2, 2, 3))
    sweep = Btf.from_array(data, btf.views, in_a_plane)
    save_btf(sweep, tmp_path / "sweep.zarr")
    back = open_btf(tmp_path / "sweep.zarr")
    np.testing.assert_allclose(back.to_array(), data, rtol=1e-6)
    with pytest.raises(BtfclError, match="sweep directions: the directions are collinear"):
        back.lights.triangulation  # noqa: B018


def test_exr_folders_report_their_format(rng, tmp_path):
    save_btf(random_btf(rng), tmp_path / "f")
    assert describe_format(tmp_path / "f") == "exr-folder"
    assert open_btf(tmp_path / "f").provenance["format"] == "exr-folder"
    spec = json.loads((tmp_path / "f" / "directions.json").read_text())
    assert spec["written_by"] == "btfcl"


def test_unwritable_folders_are_reported(rng, tmp_path):
    """No process, root included, can create entries in /proc or under a regular file, so
    these fail for every user; the error names the target and nothing is left behind."""
    (tmp_path / "blocker").write_text("a file")
    cases = {Path("/proc/btfcl-test/x.npz"): r"(cannot create the folder|is not writable)",
             Path("/proc/btfcl-test.npz"): r"(No such file|is not writable)",
             Path("/proc/btfcl-test.zarr"): r"(No such file|is not writable)",
             tmp_path / "blocker" / "sub" / "x.npz": r": .*blocker is not a folder"}
    for target, reason in cases.items():
        with pytest.raises(OutputError, match=rf"^cannot write {re.escape(str(target))}.*{reason}"):
            save_btf(random_btf(rng), target)
    assert not [p for p in Path("/proc").iterdir() if "btfcl" in p.name]
    assert [p.name for p in tmp_path.iterdir()] == ["blocker"]


def tiny_model() -> ModelOutput:
    """A model output of one texture (two 2 x 3 slots) and one map, written by hand."""
    layout = SlotLayout.plan(2, 2, 3, 1)
    manifest = {"model": "test", "parameters": {}, "height": 2, "width": 3, "views": {},
                "lights": {}}
    return ModelOutput(manifest, {"t": TextureSet(layout, "half", layout.allocate("half"))},
                       {"m": np.zeros((2, 3), np.uint8)})


@pytest.mark.parametrize(("name", "extra"), [
    ("model", "notes.txt"), ("model", "old/"), ("s.zarr", "notes.txt"),
    ("s.zarr", "data/notes.txt"), ("s.zarr", "data/c/0/notes"), ("s.zarr", "data/c/9"),
    ("s.zarr", "data/c/0/0/0/0/0.bak"), ("e", "notes.txt"), ("e", "old/"),
])
def test_btfcl_folders_holding_other_files_are_not_replaced(rng, tmp_path, name, extra):
    def write():
        if name == "model":
            write_model(tiny_model(), target)
        else:
            save_btf(random_btf(rng), target)

    target = tmp_path / name
    write()
    write()                                   # btfcl's own output alone is replaced
    stray = target / extra.rstrip("/")
    if extra.endswith("/"):
        stray.mkdir()
    else:
        stray.parent.mkdir(parents=True, exist_ok=True)
        stray.write_text("mine")
    message = (rf"{re.escape(str(target))} holds '{extra.rstrip('/')}', which btfcl did not "
               "write: the folder is not only btfcl's output")
    with pytest.raises(OutputError, match=message):
        write()
    assert stray.exists() and (stray.is_dir() or stray.read_text() == "mine")
    assert [p.name for p in tmp_path.iterdir()] == [name]


def test_model_folders_with_an_unreadable_manifest_are_not_replaced(tmp_path):
    target = tmp_path / "model"
    write_model(tiny_model(), target)
    manifest = json.loads((target / "manifest.json").read_text())
    manifest["textures"]["t"]["files"] = "t_0_000.exr"        # not a list of lists
    (target / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(OutputError, match="exists and is not a btfcl output"):
        write_model(tiny_model(), target)
    assert (target / "t_0_000.exr").is_file()


def set_manifest(folder: Path, change) -> dict:
    """Apply ``change`` to the folder's manifest.json and return it as read back."""
    manifest = json.loads((folder / "manifest.json").read_text())
    change(manifest)
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return read_manifest(folder)


def test_manifest_file_names_must_stay_inside_the_folder(tmp_path, monkeypatch):
    folder = tmp_path / "model"
    write_model(tiny_model(), folder)
    listed = read_manifest(folder)["textures"]["t"]["files"][0]
    # valid files outside the folder, which an unchecked name would read without complaint
    shutil.copy(folder / listed[0], tmp_path / "x.exr")
    shutil.copy(folder / "m.npy", tmp_path / "x.npy")
    (folder / "link.exr").symlink_to(tmp_path / "x.exr")
    (folder / "link.npy").symlink_to(tmp_path / "x.npy")
    opened = []
    real_file = textures_module.OpenEXR.File
    monkeypatch.setattr(textures_module.OpenEXR, "File",
                        lambda path, *args, **kwargs: opened.append(path)
                        or real_file(path, *args, **kwargs))
    where = re.escape(str(folder / "manifest.json"))
    for bad in ("../x", str(tmp_path / "x"), "sub/../../x", "..", "link"):
        exr, npy = (bad if bad == ".." else f"{bad}.{suffix}" for suffix in ("exr", "npy"))

        def change(manifest, exr=exr, npy=npy):
            manifest["textures"]["t"]["files"] = [[listed[0], exr]]
            manifest["maps"]["m"] = npy

        manifest = set_manifest(folder, change)
        with pytest.raises(FormatError, match=rf"^{where}: file name {re.escape(repr(exr))} "):
            read_textures(folder, manifest)
        assert opened == []                   # refused before any layer was opened
        with pytest.raises(FormatError, match=rf"^{where}: file name {re.escape(repr(npy))} "):
            read_map(folder, manifest, "m")
    manifest = set_manifest(folder, lambda m: m["textures"]["t"].update(files=[[listed[0], 3]]))
    with pytest.raises(FormatError, match=rf"^{where}: file name 3 is not a string"):
        read_textures(folder, manifest)


@pytest.mark.parametrize("name", ["h.npz", "h.zarr", "h"])
def test_half_storage_refuses_values_beyond_the_half_range(rng, tmp_path, name):
    btf = random_btf(rng)
    data = btf.to_array()
    data[0, 0, 0, 0, 0] = 1e5                     # a half float holds at most 65504
    with pytest.raises(BtfclError, match=r"values up to 100000 exceed the half-float range"):
        save_btf(Btf.from_array(data, btf.views, btf.lights), tmp_path / name, half=True)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("model", ["laf", "slaf", "rf", "pca", "lpca"])
def test_outputs_hold_only_the_textures_their_runtime_samples(rng, model):
    """Every texture of an output is a sampler of its model's GLSL host code, and the other
    way round: LAF holds no direction lookups, SLAF and RF the views' only."""
    from btfcl.glsl.source import samplers
    from btfcl.models.driver import fit_model

    options = {"laf": {"lobes": 1, "iterations": 3}, "slaf": {"lobes": 1, "iterations": 3},
               "rf": {"lobes": 1, "iterations": 3}, "pca": {"components": 2},
               "lpca": {"clusters": 2, "components": 1, "training_texels": 0}}[model]
    output = fit_model(model, random_btf(rng), **options)
    manifest = {**output.manifest, "textures": {
        name: {"files": [[""]] * len(t.arrays)} for name, t in output.textures.items()}}
    assert set(output.textures) == {s.texture for s in samplers(manifest)}
    lookups = {name for name in output.textures if name.startswith("lookup_")}
    assert lookups == {"laf": set(), "slaf": {"lookup_views"}, "rf": {"lookup_views"},
                       "pca": {"lookup_views", "lookup_lights"},
                       "lpca": {"lookup_views", "lookup_lights"}}[model]
    assert all(output.textures[name].precision == "uint16" for name in lookups)


def test_a_tile_put_into_many_slots_equals_one_slot_at_a_time(rng):
    # three texture arrays of 4, 4 and 1 layers of 3 x 2 slots; the slots span all three
    layout = SlotLayout(count=50, height=4, width=5, channels=3, tiles_x=3, tiles_y=2,
                        layers=4, arrays=3)
    slots = rng.permutation(50)[:31]
    values = rng.random((len(slots), 2, 3, 3)).astype(np.float32)
    rows, cols = slice(1, 3), slice(2, 5)
    one_by_one, at_once = layout.allocate("float"), layout.allocate("float")
    for slot, image in zip(slots, values, strict=True):
        layout.put(one_by_one, slot, rows, cols, image)
    layout.put_many(at_once, slots, rows, cols, values)
    assert all(np.array_equal(a, b) for a, b in zip(one_by_one, at_once, strict=True))
    assert all(np.array_equal(layout.get(at_once, s, rows, cols), image)
               for s, image in zip(slots, values, strict=True))


def test_layers_written_on_every_core_read_back_in_order(rng, tmp_path):
    # 40 MiB of layers: over PARALLEL_BYTES, so they are written in slabs side by side
    layers = rng.random((10, 512, 512, 4)).astype(np.float32)
    files = textures_module.write_layers(tmp_path, "t", layers, "float")
    assert files == [f"t_{i:03d}.exr" for i in range(10)]
    assert np.array_equal(textures_module.read_layers(tmp_path, files, 4, "float"), layers)


@pytest.mark.parametrize("precision", ["half", "float", "uint16", "uint"])
@pytest.mark.parametrize("channels", [1, 2, 3, 4])
def test_layers_of_every_channel_count_read_back(rng, tmp_path, channels, precision):
    # OpenEXR groups R, G, B (and A) into one interleaved array and leaves 1 or 2 apart
    dtype = textures_module.DTYPES[precision]
    layers = rng.integers(0, 1000, (3, 5, 7, channels)).astype(dtype)
    files = textures_module.write_layers(tmp_path, "t", layers, precision)
    back = textures_module.read_layers(tmp_path, files, channels, precision)
    assert back.dtype == dtype and np.array_equal(back, layers)
    # fewer channels than a layer holds: the first ones
    if channels > 1:
        np.testing.assert_array_equal(
            textures_module.read_layers(tmp_path, files, channels - 1, precision),
            layers[..., :channels - 1])


def test_layers_of_another_size_or_lacking_channels_are_refused(rng, tmp_path):
    layers = rng.random((2, 4, 6, 3)).astype(np.float16)
    files = textures_module.write_layers(tmp_path, "t", layers, "half")
    textures_module.write_layers(tmp_path, "odd", layers[:1, :3], "half")
    shutil.copy(tmp_path / "odd_000.exr", tmp_path / files[1])
    with pytest.raises(FormatError, match=r"differ in size: t_001.exr holds \(3, 6\)"):
        textures_module.read_layers(tmp_path, files, 3, "half")
    with pytest.raises(FormatError, match="lacks channel"):
        textures_module.read_layers(tmp_path, files[:1], 4, "half")
    with pytest.raises(FormatError, match="lists no layer files"):
        textures_module.read_layers(tmp_path, [], 3, "half")


def test_what_is_not_a_model_output_is_named(tmp_path):
    (tmp_path / "data.npz").write_bytes(b"not a folder")
    with pytest.raises(FormatError, match=r"data.npz: not a btfcl model output \(a file"):
        read_manifest(tmp_path / "data.npz")
    with pytest.raises(FormatError, match=r"empty: not a btfcl model output \(no manifest"):
        read_manifest(tmp_path / "empty")
    from btfcl.models import fit_model

    folder = tmp_path / "fit"
    write_model(fit_model("laf", random_btf(np.random.default_rng(1), 3, 4, 2, 2), lobes=1,
                          starts=1, iterations=3), folder)
    (folder / "manifest.json").unlink()
    with pytest.raises(FormatError, match="fit: a fitted model's output folder without its "
                                          "manifest.json"):
        describe_format(folder)
