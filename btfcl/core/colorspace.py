"""sRGB transfer functions, luminance and CIE 1976 L*a*b* of linear values."""

import numpy as np

# Linear sRGB (Rec. 709 primaries, D65; DESIGN.md) to CIE XYZ: IEC 61966-2-1's matrix, as
# colour-science has it; its middle row weighs luminance.
SRGB_TO_XYZ = np.array([[0.4124, 0.3576, 0.1805],
                        [0.2126, 0.7152, 0.0722],
                        [0.0193, 0.1192, 0.9505]])
LUMINANCE_WEIGHTS = SRGB_TO_XYZ[1]
D65_XY = (0.3127, 0.3290)              # the white point's chromaticity
D65_XYZ = np.array([D65_XY[0] / D65_XY[1], 1.0, (1 - D65_XY[0] - D65_XY[1]) / D65_XY[1]])
LAB_EPSILON, LAB_KAPPA = 216 / 24389, 24389 / 27      # CIE's exact constants


def srgb_to_linear(encoded: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 decoding of sRGB values in [0, 1] to linear values."""
    e = np.asarray(encoded, dtype=np.float64)
    return np.where(e <= 0.04045, e / 12.92, ((e + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 encoding of linear values, clipped to [0, 1]."""
    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def luminance(rgb: np.ndarray) -> np.ndarray:
    """Y = 0.2126 R + 0.7152 G + 0.0722 B of linear RGB with channels last."""
    return np.asarray(rgb) @ LUMINANCE_WEIGHTS.astype(np.asarray(rgb).dtype, copy=False)


# Decoding table for 8-bit sRGB images: index = stored byte.
SRGB8_TO_LINEAR = srgb_to_linear(np.arange(256) / 255.0).astype(np.float32)


def srgb_to_lab(rgb: np.ndarray, dtype: type[np.floating] = np.float64) -> tuple[np.ndarray, ...]:
    """CIE L*, a*, b* (each (N,), ``dtype``) of linear sRGB colours (N, 3) whose white is
    (1, 1, 1), relative to D65: colour-science's ``XYZ_to_Lab`` of the XYZ that
    :data:`SRGB_TO_XYZ` gives, computed in ``dtype``."""
    to_relative = (SRGB_TO_XYZ / D65_XYZ[:, None]).T.astype(dtype)
    xyz = np.asarray(rgb, dtype) @ to_relative             # X / Xn, Y / Yn, Z / Zn
    # the linear part only below LAB_EPSILON, where it is taken (no overflow beyond)
    linear = (LAB_KAPPA * np.minimum(xyz, LAB_EPSILON) + 16) / 116
    f = np.where(xyz > LAB_EPSILON, np.cbrt(xyz), linear).astype(dtype, copy=False)
    return 116 * f[:, 1] - 16, 500 * (f[:, 0] - f[:, 1]), 200 * (f[:, 1] - f[:, 2])
