"""Storage precisions: RGB9E5 rounding and packing against the OpenGL specification's
encoding, its byte count, signed normalised 8-bit codes at their edges, and the rule that
chooses a precision."""

import warnings

import numpy as np
import pytest

from btfcl.core.errors import BtfclError
from btfcl.core.precision import (
    RGB9E5_MAX,
    choose_precision,
    rgb9e5_values,
    rgb9e5_words,
    snorm_codes,
    snorm_multipliers,
    stored,
    texel_bytes,
)


def reference_rgb9e5(rgb: np.ndarray) -> np.ndarray:
    """RGB9E5 by search, float64: per texel the smallest biased exponent e in 0..31 whose
    step 2^(e - 24) holds the largest clamped channel in a 9-bit mantissa after rounding
    (the shared exponent the OpenGL 4.6 encoding, section 8.5.2, arrives at), each channel
    then rounded to the nearest multiple of that step."""
    clamped = np.clip(np.nan_to_num(rgb, nan=0.0), 0, RGB9E5_MAX)
    largest = clamped.max(-1)
    chosen = np.full(largest.shape, 31)
    for e in range(31, -1, -1):
        fits = np.floor(largest / 2.0 ** (e - 24) + 0.5) <= 511
        chosen = np.where(fits, e, chosen)
    step = 2.0 ** (chosen - 24)[..., None]
    return np.floor(clamped / step + 0.5) * step


def decoded_words(words: np.ndarray) -> np.ndarray:
    """What GL_UNSIGNED_INT_5_9_9_9_REV words (..., 1) decode to: mantissa * 2^(e - 24)."""
    words = words[..., 0].astype(np.int64)
    mantissas = np.stack([(words >> shift) & 511 for shift in (0, 9, 18)], -1)
    return mantissas * 2.0 ** ((words >> 27) - 24)[..., None]


def test_rgb9e5_rounds_as_the_specification_and_packs_what_it_rounds(rng):
    rgb = rng.lognormal(0, 6, (20000, 3)) * rng.choice([1, 1, 1, -1, 0], (20000, 3))
    rgb[:8] = [[0, 0, 0], [1, 0.5, 0.25], [RGB9E5_MAX, 1, 2], [7e4, 1, -3], [np.nan, 1, 2],
               [2.0**-30, 0, 0], [511.6, 1, 0], [0.99951171875, 0, 0]]
    values = rgb9e5_values(rgb)
    np.testing.assert_array_equal(values, reference_rgb9e5(rgb))
    np.testing.assert_array_equal(decoded_words(rgb9e5_words(rgb)), values)
    np.testing.assert_array_equal(values.astype(np.float16).astype(np.float64), values)
    assert values[2, 0] == values[3, 0] == RGB9E5_MAX and values[3, 2] == 0
    clamped = np.clip(np.nan_to_num(rgb), 0, RGB9E5_MAX).max(-1)
    large = clamped > 2.0**-14
    relative = np.abs(values.max(-1) - clamped)[large] / clamped[large]
    assert relative.max() <= 2.0**-9                     # half a step of a 9-bit mantissa
    np.testing.assert_array_equal(stored(values, "rgb9e5").astype(np.float64), values)


def test_an_rgb9e5_texel_takes_four_bytes_of_rgb_only():
    assert texel_bytes("rgb9e5", 3) == 4
    assert texel_bytes("half", 3) == 6 and texel_bytes("snorm8", 4) == 4
    with pytest.raises(BtfclError, match="rgb9e5 textures hold RGB, not 4 channels"):
        texel_bytes("rgb9e5", 4)


def test_auto_takes_the_fewest_bytes_within_one_percent_and_in_range():
    eps = {"rgb9e5": 0.1009, "half": 0.1005, "float": 0.1}
    assert choose_precision("auto", eps, fits_half=True) == "rgb9e5"
    assert choose_precision("auto", {**eps, "rgb9e5": 0.1011}, fits_half=True) == "half"
    assert choose_precision("auto", eps, fits_half=False) == "float"
    with pytest.raises(BtfclError, match="exceed the half-float range"):
        choose_precision("rgb9e5", eps, fits_half=False)
    with pytest.raises(BtfclError, match="stores rgb9e5, half, float textures, not snorm8"):
        choose_precision("snorm8", eps, fits_half=True)


def test_snorm_codes_at_the_edges():
    """A scale of 0 codes everything 0, infinities included, without warnings; values beyond
    the scale clamp to +-127; a multiplier is float32's 127 / scale."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        codes = snorm_codes(np.array([np.inf, -np.inf, 1.0, 3e38]),
                            np.array([0.0, 0.0, 0.0, 1.0]))
    np.testing.assert_array_equal(codes, [0, 0, 0, 127])
    np.testing.assert_array_equal(snorm_codes(np.array([-2.0, 0.5, 2.0]), 1.0), [-127, 64, 127])
    assert snorm_multipliers(2.0) == np.float32(63.5) and snorm_multipliers(0.0) == 0
