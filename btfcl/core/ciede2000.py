"""CIEDE2000 colour differences of linear sRGB pairs, in float32 NumPy.

The formula is Sharma, Wu and Dalal (2005) with kL = kC = kH = 1, the one colour-science's
``delta_E(..., method="CIE 2000")`` implements; computed in float64, this code equals that one
to 1e-10 (tests/test_ciede2000.py). ``btfcl eval`` takes it in float32, where NumPy's
transcendentals are SIMD: about 4.5 times faster than colour-science's code, within 2e-4
per pair and 4e-8 (relative) in the mean on 2.1M of the stone's colour pairs (the table of
``python -m benchmarks.run --only foundation`` in docs/benchmarks.md).
"""

from __future__ import annotations

import numpy as np

from btfcl.core.colorspace import srgb_to_lab


def _chroma_share(chroma: np.ndarray) -> np.ndarray:
    """sqrt(C^7 / (C^7 + 25^7)), as 1 / sqrt(1 + (25 / C)^7) so that no power overflows
    (0 at C = 0)."""
    with np.errstate(divide="ignore", over="ignore"):
        ratio = chroma.dtype.type(25.0) / chroma
        square = ratio * ratio
        seventh = square * square * square * ratio      # NumPy's ** 7 is a slow powf
    return 1 / np.sqrt(1 + seventh)


def _hue_degrees(b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """atan2(b, a) in degrees, in [0, 360] (360 only where float32 rounds a tiny negative
    angle plus 360 up to it, the same hue as 0)."""
    hue = np.degrees(np.arctan2(b, a))
    return np.where(hue < 0, hue + 360, hue)


def delta_e_2000(first: np.ndarray, second: np.ndarray,
                 dtype: type[np.floating] = np.float32) -> np.ndarray:
    """CIEDE2000 between linear sRGB colours ``first`` and ``second`` (N, 3; white (1, 1, 1))
    through CIE L*a*b* (D65), computed in ``dtype``: (N,)."""
    one = dtype(1)
    l1, a1, b1 = srgb_to_lab(first, dtype)
    l2, a2, b2 = srgb_to_lab(second, dtype)
    # a* stretched by 1 + G: neutral colours get hues that follow the chroma's
    g = (one - _chroma_share((np.hypot(a1, b1) + np.hypot(a2, b2)) / 2)) / 2
    a1, a2 = (one + g) * a1, (one + g) * a2
    c1, c2 = np.hypot(a1, b1), np.hypot(a2, b2)
    h1, h2 = _hue_degrees(b1, a1), _hue_degrees(b2, a2)
    achromatic = c1 * c2 == 0                       # a hue is undefined: the rules below
    turn = h2 - h1                                  # the hue difference, within +-180
    turn = np.where(turn > 180, turn - 360, np.where(turn < -180, turn + 360, turn))
    turn = np.where(achromatic, 0, turn)
    delta_hue = 2 * np.sqrt(c1 * c2) * np.sin(np.radians(turn / 2))
    # the mean hue, across 0 / 360 where the two lie more than 180 apart
    total = h1 + h2
    mean_hue = np.where(np.abs(h1 - h2) <= 180, total,
                        np.where(total < 360, total + 360, total - 360)) / 2
    mean_hue = np.radians(np.where(achromatic, total, mean_hue))
    t = (one - dtype(0.17) * np.cos(mean_hue - dtype(np.radians(30)))
         + dtype(0.24) * np.cos(2 * mean_hue)
         + dtype(0.32) * np.cos(3 * mean_hue + dtype(np.radians(6)))
         - dtype(0.20) * np.cos(4 * mean_hue - dtype(np.radians(63))))
    rotation = dtype(30) * np.exp(-np.square((np.degrees(mean_hue) - 275) / 25))   # degrees
    mean_lightness, mean_chroma = (l1 + l2) / 2, (c1 + c2) / 2
    offset = np.square(mean_lightness - 50)
    s_l = one + dtype(0.015) * offset / np.sqrt(20 + offset)
    s_c = one + dtype(0.045) * mean_chroma
    s_h = one + dtype(0.015) * mean_chroma * t
    r_t = -2 * _chroma_share(mean_chroma) * np.sin(np.radians(2 * rotation))
    lightness, chroma, hue = (l2 - l1) / s_l, (c2 - c1) / s_c, delta_hue / s_h
    return np.sqrt(lightness * lightness + chroma * chroma + hue * hue + r_t * chroma * hue)
