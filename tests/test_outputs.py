"""Outputs are atomic and never replace what btfcl did not write."""

import json
import os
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


def test_sigterm_removes_partial_output(tmp_path):
    target = tmp_path / "big.npz"
    process = subprocess.Popen([sys.executable, "-m", "btfcl.cli", "-q", "synth", "stone",
                                "-o", str(target), "--size", "96"], cwd=tmp_path)
    time.sleep(4.0)
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=60) != 0
    assert list(tmp_path.iterdir()) == []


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
    with pytest.raises(FormatError, match="hold NaN: chunks are missing"):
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


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into read-only folders")
def test_unwritable_folders_are_reported(rng, tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    with pytest.raises(OutputError, match="is not writable"):
        save_btf(random_btf(rng), locked / "x.npz")
