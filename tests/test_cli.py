"""The command line as a user runs it (click's runner, in a temporary folder)."""

import json

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

from btfcl.cli import main
from btfcl.io import open_btf


@pytest.fixture(scope="module")
def material(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli")
    result = CliRunner().invoke(main, ["synth", "stone", "-o", str(folder / "s.npz"),
                                       "--size", "16", "--seed", "2"])
    assert result.exit_code == 0, result.output
    return folder / "s.npz"


def run(*args):
    result = CliRunner().invoke(main, [str(a) for a in args])
    return result.exit_code, result.output


def test_synth_then_eval_against_itself_reports_zero(material):
    code, output = run("eval", material, material, "--json")
    assert code == 0
    summary = json.loads(output)
    assert summary["eps_avg"] == summary["eps_max"] == 0.0
    assert summary["rmse"] == 0.0 and summary["psnr_db"] is None
    assert summary["texels"] == 16 * 16


def test_eval_table_and_error_map(material, tmp_path):
    data = open_btf(material)
    noisy = data.load()
    noisy.source.array *= 1.05
    from btfcl.io import save_btf

    save_btf(noisy, tmp_path / "n.zarr")
    code, output = run("eval", tmp_path / "n.zarr", material, "--error-map",
                       tmp_path / "map.png", "--tile", "5x7")
    assert code == 0 and "eps avg / min / max" in output and "PSNR" in output
    assert Image.open(tmp_path / "map.png").size[0] > 100
    code, output = run("eval", tmp_path / "n.zarr", material, "--error-map",
                       tmp_path / "map.npy", "--json", "--no-ciede2000")
    eps = np.load(tmp_path / "map.npy")
    assert eps.shape == (16, 16) and json.loads(output)["eps_avg"] == pytest.approx(eps.mean())
    assert json.loads(output)["ciede2000_mean"] is None


def test_info_show_and_convert(material, tmp_path):
    code, output = run("info", material)
    assert code == 0 and "81 (ubo2003" in output and "16 x 16" in output
    code, output = run("info", material, "--json", "--no-stats")
    assert json.loads(output)["views"]["count"] == 81
    code, output = run("show", material, "--view", "45,20", "--light", "3", "-o",
                       tmp_path / "one.png")
    assert code == 0 and Image.open(tmp_path / "one.png").size == (16, 16)
    code, output = run("show", material, "--sheet", "-o", tmp_path / "sheet.png")
    assert code == 0 and Image.open(tmp_path / "sheet.png").size[0] > 400
    code, output = run("convert", material, tmp_path / "s.zarr")
    assert code == 0 and "81 views x 81 lights" in output
    np.testing.assert_array_equal(open_btf(tmp_path / "s.zarr").to_array(),
                                  open_btf(material).to_array())


def test_synth_streams_into_a_store(tmp_path):
    code, output = run("synth", "metal", "-o", tmp_path / "m.zarr", "--size", "6",
                       "--directions", "ubo2014")
    assert code == 0, output
    btf = open_btf(tmp_path / "m.zarr")
    assert btf.shape == (151, 151, 6, 6, 3) and btf.provenance["material"] == "metal"
    assert np.all(np.isfinite(btf.to_array()))


def test_errors_are_one_line_messages(material, tmp_path):
    (tmp_path / "x.txt").write_text("hello")
    code, output = run("info", tmp_path / "x.txt")
    assert code == 1 and "Error: " in output and "unknown BTF format '.txt'" in output
    assert "Traceback" not in output
    code, output = run("show", material, "--view", "44,20", "-o", tmp_path / "v.png")
    assert code == 1 and "not in the ubo2003 set" in output
    code, output = run("--device", "no-such-device", "synth", "stone", "-o",
                       tmp_path / "a.npz", "--size", "4")
    assert code == 1 and "no OpenCL device matches 'no-such-device'" in output
    assert not (tmp_path / "a.npz").exists()
    code, output = run("eval", material, material, "--tile", "7by3")
    assert code == 2 and "expected ROWSxCOLS" in output


def test_devices_lists_the_default(monkeypatch):
    code, output = run("devices")
    assert code == 0 and output.count("\n* ") == 1 and "compute units" in output
    code, output = run("devices", "--json")
    assert json.loads(output)[0]["compute_units"] >= 1


@pytest.mark.parametrize(("args", "message"), [
    (["synth", "stone", "-o", "a.npz", "--size", "-4"], "Invalid value for '--size'"),
    (["synth", "stone", "-o", "a.npz", "--seed", "-1"], "Invalid value for '--seed'"),
])
def test_option_ranges(args, message, tmp_path):
    code, output = run(*args)
    assert code == 2 and message in output


def test_show_rejects_bad_exposure_formats_and_directions(material, tmp_path):
    for args, message in (
        (["--exposure", "0"], "exposure must be a positive number"),
        (["--exposure", "nan"], "exposure must be a positive number"),
        (["--view", "nan,0"], "is not finite"),
    ):
        code, output = run("show", material, "-o", tmp_path / "x.png", *args)
        assert code == 1 and message in output, output
    code, output = run("show", material, "-o", tmp_path / "x.txt")
    assert code == 1 and "write images as .png, .jpg, .jpeg" in output
    code, output = run("show", material, "-o", tmp_path / "x.jpg")
    assert code == 0 and Image.open(tmp_path / "x.jpg").format == "JPEG"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.jpg"]


def test_in_memory_synth_that_does_not_fit_is_refused(tmp_path):
    code, output = run("synth", "stone", "-o", tmp_path / "big.npz", "--size", "4096")
    assert code == 1 and "write to a chunked store instead" in output


@pytest.mark.parametrize(("model", "options"), [
    ("pca", ["--components", "4"]),
    ("lpca", ["--clusters", "4", "--components", "2", "--training-texels", "100",
              "--iterations", "5"]),
    ("rf", ["--lobes", "1", "--starts", "2", "--iterations", "10"]),
])
def test_fit_then_info_eval_and_show_the_output(material, tmp_path, model, options):
    out = tmp_path / model
    code, output = run("fit", material, "--model", model, "-o", out, "--json", *options)
    assert code == 0, output
    summary = json.loads(output)
    assert summary["model"] == model and summary["eps_avg"] > 0
    phases = {"pca": {"read", "gram", "eigen", "projection"},
              "lpca": {"read", "seeding", "assignment", "update", "projection", "error"},
              "rf": {"read", "fit"}}
    assert set(summary["phases"]) == phases[model]
    if model == "rf":
        assert summary["parameters"] == {"lobes": 1, "starts": 2, "iterations": 10}
        assert sum(summary["lm"]["status"].values()) == 81 * 16 * 16
    code, output = run("eval", out, material, "--json", "--no-ciede2000")
    assert code == 0
    assert json.loads(output)["eps_avg"] == pytest.approx(summary["eps_avg"], rel=1e-5)
    code, output = run("info", out, "--no-stats")
    assert code == 0 and f"model       {model}" in output and "per texel" in output
    code, output = run("info", out, "--no-stats", "--json")
    listed = json.loads(output)
    textures, storage = listed["texture_bytes"], listed["manifest"]["storage"]
    assert set(textures) == set(listed["manifest"]["textures"])
    # GPU bytes are the storage the manifest counts; files hold at least as many (headers,
    # 16-bit lookups in EXR's 32-bit integers)
    assert sum(t["uploaded_bytes"] for t in textures.values()) == storage["stored_bytes"]
    assert all(t["file_bytes"] >= t["uploaded_bytes"] for t in textures.values())
    total = [line.split() for line in run("info", out, "--no-stats")[1].splitlines()
             if line.split()[:1] == ["total"]]
    assert int(total[0][2]) == storage["stored_bytes"]
    code, output = run("show", out, "--view", "0", "--light", "5", "-o", tmp_path / "m.png")
    assert code == 0


def test_fit_errors(material, tmp_path):
    code, output = run("fit", material, "--model", "lpca", "--clusters", "999",
                       "--training-texels", "50", "-o", tmp_path / "x")
    assert code == 1 and "need at least as many training texels" in output
    assert not (tmp_path / "x").exists()
    code, output = run("fit", material, "--model", "wavelets", "-o", tmp_path / "y")
    assert code == 2 and "Invalid value for '--model'" in output
    code, output = run("fit", material, "--model", "pca", "--clusters", "4", "-o",
                       tmp_path / "z")
    assert code == 2 and "--clusters applies to --model lpca" in output
    code, output = run("fit", material, "--model", "pca", "--lobes", "2", "-o", tmp_path / "z")
    assert code == 2 and "--lobes applies to --model laf, slaf or rf" in output
    code, output = run("fit", material, "--model", "laf", "--components", "2", "-o",
                       tmp_path / "z")
    assert code == 2 and "--components applies to --model pca or lpca" in output


def test_fit_with_mipmaps_writes_and_reports_the_levels(material, tmp_path):
    code, output = run("fit", material, "--model", "pca", "--components", "2", "--mipmaps",
                       "-o", tmp_path / "levels")
    assert code == 0, output
    assert "mip levels  4 down to 1 x 1 texels (filtered)" in output     # 16 -> 8, 4, 2, 1
    code, output = run("fit", material, "--model", "pca", "--mipmaps", "--mask-nonfinite",
                       "-o", tmp_path / "masked")
    assert code == 2 and "--mipmaps and --mask-nonfinite do not combine" in output


def test_outputs_that_would_destroy_input_or_a_folder_are_refused_before_any_work(
        material, tmp_path, monkeypatch):
    import btfcl.models
    import btfcl.synth.render

    def never(*args, **kwargs):
        raise AssertionError("the work started before the output was checked")

    store = tmp_path / "s.zarr"
    assert run("-q", "convert", material, store)[0] == 0
    monkeypatch.setattr(btfcl.models, "fit_model", never)
    monkeypatch.setattr(btfcl.synth.render, "synthesize", never)
    kept = material.read_bytes()
    code, output = run("-q", "fit", store, "--model", "pca", "-o", store)
    assert code == 1 and f"the output {store} is the input {store}" in output
    for source, target in ((material, material), (store, store), (store.as_uri(), store)):
        code, output = run("-q", "convert", source, target)
        assert code == 1 and "is the input" in output
    assert material.read_bytes() == kept
    np.testing.assert_array_equal(open_btf(store).to_array(), open_btf(material).to_array())
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("a folder of the user's")
    code, output = run("-q", "fit", material, "--model", "laf", "-o", mine)
    assert code == 1 and "mine exists and is not a btfcl output" in output
    code, output = run("-q", "fit", material, "--model", "laf", "-o", tmp_path / "x" / "..")
    assert code == 1 and "is not a file or folder name" in output
    for target, message in ((mine, "mine exists and is not a btfcl output"),
                            (tmp_path / "s.png", "cannot write '.png'")):
        code, output = run("-q", "synth", "stone", "--size", "8", "-o", target)
        assert code == 1 and message in output
    assert (mine / "notes.txt").read_text() == "a folder of the user's"
    monkeypatch.undo()
    assert run("-q", "fit", material, "--model", "pca", "--components", "2", "-o",
               tmp_path / "pca")[0] == 0
    code, output = run("-q", "web", tmp_path / "pca", "-o", tmp_path / "pca")
    assert code == 1 and "is the input" in output
    code, output = run("-q", "web", tmp_path / "pca", "-o", tmp_path / "pca" / "web")
    assert code == 1 and "lies inside the input" in output
    assert (tmp_path / "pca" / "manifest.json").is_file()
