"""A wheel carries the kernels and shaders and works outside the checkout."""

import os
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_ships_kernels_and_runs_outside_the_checkout(tmp_path):
    subprocess.run([sys.executable, "-m", "hatchling", "build", "-t", "wheel", "-d",
                    str(tmp_path)], cwd=ROOT, check=True, capture_output=True)
    wheel = next(tmp_path.glob("btfcl-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    kernels = sorted(p.name for p in (ROOT / "kernels").iterdir())
    assert all(f"btfcl/kernels/{k}" in names for k in kernels)
    shaders = sorted(p.name for p in (ROOT / "runtime_glsl").iterdir())
    assert shaders and all(f"btfcl/runtime_glsl/{s}" in names for s in shaders)
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    script = ("import btfcl.core.resources as r, btfcl.synth.render as s; "
              "print(r.kernel_dir()); "
              "from btfcl.core.directions import DirectionSet as D; "
              "d = D([0, 40, 40], [0, 0, 90]); "
              "print(s.synthesize('stone', 4, d, d).to_array().shape)")
    env = {**os.environ, "PYTHONPATH": str(site)}
    out = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env, check=True,
                         capture_output=True, text=True).stdout.split("\n")
    assert out[0] == str(site / "btfcl" / "kernels")
    assert out[1] == "(3, 3, 4, 4, 3)"
