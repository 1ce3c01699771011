"""sRGB transfer functions and luminance on linear values."""

import numpy as np

# Rec. 709 / sRGB primaries, D65 (DESIGN.md).
LUMINANCE_WEIGHTS = np.array([0.2126, 0.7152, 0.0722])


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
