"""btfcl.core.ciede2000 against colour-science's CIEDE2000 (its float64 reference)."""

import subprocess
import sys
import warnings
from pathlib import Path

import colour
import numpy as np
import pytest

from btfcl.core.ciede2000 import delta_e_2000
from btfcl.core.colorspace import D65_XY, LUMINANCE_WEIGHTS, SRGB_TO_XYZ, srgb_to_lab

SRGB = colour.RGB_COLOURSPACES["sRGB"]


def colour_lab(rgb: np.ndarray) -> np.ndarray:
    return colour.XYZ_to_Lab(np.asarray(rgb, np.float64) @ SRGB.matrix_RGB_to_XYZ.T,
                             illuminant=SRGB.whitepoint)


def colour_delta_e(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    return colour.delta_E(colour_lab(first), colour_lab(second), method="CIE 2000")


def awkward_pairs(rng, n: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (n, 3) float32 that take every branch: near pairs as an error measure has them,
    greys and blacks (no hue), the dark linear part of L*, hues 180 degrees apart and across
    0 / 360, blues (the rotation term), values above 1 (HDR) and far apart colours."""
    first = rng.uniform(0, 1, (n, 3)) ** 2
    second = first * rng.normal(1, 0.05, (n, 3))
    grey = rng.uniform(0, 1, (64, 1))
    first[:64], second[:64] = grey, grey + rng.normal(0, 1e-3, (64, 3))
    first[64:72], second[64:68] = 0.0, 0.0
    first[72:136] = rng.uniform(0, 0.005, (64, 3))            # L* below its cube-root part
    # opposite hues around a grey (a* and b* swap sign), and hues either side of a* > 0, b* = 0
    first[136:200] = 0.3 + np.array([0.05, -0.02, 0.01]) * rng.uniform(0.5, 1, (64, 1))
    second[136:200] = 0.3 - np.array([0.05, -0.02, 0.01]) * rng.uniform(0.5, 1, (64, 1))
    pink = np.array([0.5, 0.2, 0.3])                          # a* > 0, b* near 0
    first[200:264] = pink + rng.normal(0, 0.01, (64, 3))
    second[200:264] = pink + rng.normal(0, 0.01, (64, 3))
    first[264:328] = rng.uniform(0, 0.1, (64, 3)) + np.array([0, 0, 0.5])      # blues
    second[264:328] = first[264:328] * rng.normal(1, 0.1, (64, 3))
    first[328:392] *= 40.0                                           # HDR
    second[392:456] = rng.uniform(0, 1, (64, 3))                     # unrelated colours
    return np.abs(first).astype(np.float32), np.abs(second).astype(np.float32)


def test_colour_constants_are_colour_sciences():
    np.testing.assert_array_equal(SRGB_TO_XYZ, SRGB.matrix_RGB_to_XYZ)
    np.testing.assert_array_equal(D65_XY, SRGB.whitepoint)
    np.testing.assert_array_equal(LUMINANCE_WEIGHTS, [0.2126, 0.7152, 0.0722])


def test_lab_equals_colour_science(rng):
    rgb = np.concatenate([rng.uniform(0, 1, (512, 3)), rng.uniform(0, 0.004, (64, 3)),
                          rng.uniform(0, 50, (64, 3))])
    np.testing.assert_allclose(np.stack(srgb_to_lab(rgb), axis=-1), colour_lab(rgb),
                               rtol=1e-12, atol=1e-12)


def test_float64_equals_colour_science_on_every_branch(rng):
    first, second = awkward_pairs(rng)
    ours = delta_e_2000(first, second, np.float64)
    assert ours.dtype == np.float64
    np.testing.assert_allclose(ours, colour_delta_e(first, second), rtol=1e-10, atol=1e-10)


def test_float32_is_within_its_rounding_of_colour_science(rng):
    """Per pair within 1e-3 (a just noticeable difference is about 1); the mean, which eval
    reports, within 1e-6 relative."""
    first, second = awkward_pairs(rng)
    ours = delta_e_2000(first, second)
    expected = colour_delta_e(first, second)
    assert ours.dtype == np.float32 and np.isfinite(ours).all()
    np.testing.assert_allclose(ours, expected, rtol=0, atol=1e-3)
    assert ours.mean(dtype=np.float64) == pytest.approx(expected.mean(), rel=1e-6)


def test_equal_colours_differ_by_zero_and_extremes_stay_finite(rng):
    same = rng.uniform(0, 1, (256, 3)).astype(np.float32)
    assert not delta_e_2000(same, same).any()
    # near greys of 1e30: no power of a chroma overflows, but float32's Lab of them cancels
    # (a* and b* are differences of cube roots near 1e10), so only finiteness holds there
    greys = np.float32(1e30) * rng.uniform(0.5, 1, (16, 3)).astype(np.float32)
    assert np.isfinite(delta_e_2000(greys, greys * np.float32(1.01))).all()
    # colours of 1e30 with one channel at most half of another keep a chroma of the
    # order of L*, so float32 stays near colour-science (worst 4.5e-5 over 2000 seeds)
    colours = rng.uniform(0.5, 1, (16, 3))
    colours[np.arange(16), rng.integers(0, 3, 16)] *= 0.25
    huge = np.float32(1e30) * colours.astype(np.float32)
    ours = delta_e_2000(huge, huge * np.float32(1.01))
    np.testing.assert_allclose(ours, colour_delta_e(huge, huge * np.float32(1.01)), rtol=0,
                               atol=1e-3)


def test_eval_runs_without_importing_colour_science():
    """colour-science is a test and bench extra: ``btfcl eval``'s measures must not need it
    (nor pay its import)."""
    script = ("import sys, numpy as np\n"
              "from btfcl.core.metrics import evaluate\n"
              "from tests.conftest import random_btf\n"
              "btf = random_btf(np.random.default_rng(0), 2, 3, 4, 5)\n"
              "assert evaluate(btf, btf).ciede2000_mean == 0.0\n"
              "print('colour' in sys.modules)\n")
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         cwd=Path(__file__).parent.parent, timeout=120, check=False)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "False"


def test_huge_linear_values_give_lab_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lightness, _, _ = srgb_to_lab(np.full((4, 3), 1e36, np.float32), np.float32)
    assert np.isfinite(lightness).all()
