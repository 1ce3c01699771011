"""Helpers of the GLSL tests: the shader validator, a headless context, comparison bounds."""

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from btfcl.core.errors import BtfclError
from btfcl.models.lobes import EXPONENT_MAX

IN_CI = os.environ.get("CI") == "true"
LOBE_MODELS = ("laf", "slaf", "rf")


def glslang() -> str:
    """Path of glslangValidator; skips (fails in CI) when it is missing."""
    found = shutil.which("glslangValidator")
    if found is None:
        if IN_CI:
            pytest.fail("glslangValidator is missing in CI (.ci/run installs glslang-tools)")
        pytest.skip("glslangValidator not installed (Debian package glslang-tools)")
    return found


def shader_tools() -> None:
    """Skips (fails in CI) unless the shader-cost tools are installed."""
    missing = [t for t in ("glslangValidator", "spirv-opt", "spirv-dis") if not shutil.which(t)]
    if missing:
        if IN_CI:
            pytest.fail(f"{', '.join(missing)} missing in CI (.ci/run installs glslang-tools)")
        pytest.skip(f"{', '.join(missing)} not installed (Debian: glslang-tools spirv-tools)")


def check_compiles(source: str, target: str, folder: Path) -> None:
    """Assert that a fragment shader compiles for ``target`` (SPIR-V for vk450)."""
    validator = glslang()
    path = folder / f"shader_{target}.frag"
    path.write_text(source)
    command = [validator, str(path)]
    if target == "vk450":
        command = [validator, "-V", str(path), "-o", str(folder / "out.spv")]
    result = subprocess.run(command, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def context():
    """A headless moderngl context; skips (fails in CI) when there is none."""
    from btfcl.glsl.host import standalone_context

    try:
        return standalone_context()
    except BtfclError as error:
        if IN_CI:
            pytest.fail(f"no headless OpenGL in CI: {error}")
        pytest.skip(f"no headless OpenGL context here: {error}")


def render_tolerance(model: str, scale: float) -> float:
    """Largest |GPU - decoder| accepted: the runtime's goal is 2e-3 of the data range; float32
    shading of the linear models achieves ~1e-6 of it; a lobe cos^n amplifies the cosine's
    rounding (2^-24) n times, n up to EXPONENT_MAX, relative to lobe values that may exceed
    the data between samples."""
    return (EXPONENT_MAX * 2.0 ** -23 if model in LOBE_MODELS else 1e-5) * scale


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def random_direction(rng: np.random.Generator) -> np.ndarray:
    """A random unit direction (3,): mostly between the measured ones, 3% beyond their
    elevation (75 degrees), 0.05% below the horizon."""
    return unit(rng.normal(size=3) * [1, 1, 0.3] + [0, 0, 1])
