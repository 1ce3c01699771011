"""NumPy float64 reference of ``runtime_glsl/btf_filter.glsl``: bilinear filtering over
texels, the model evaluated at the four texel centres around a sample point and blended."""

from __future__ import annotations

import numpy as np

CORNERS = 4


def bilinear_corners(uv: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """For uv (..., 2) on a material of ``size`` (W, H): the uv of the four texel centres
    around it (..., 4, 2), corner k offset by (k & 1, k >> 1) texels, and their weights
    (..., 4), which sum to 1."""
    extent = np.asarray(size, np.float64)
    position = np.asarray(uv, np.float64) * extent - 0.5
    base = np.floor(position)
    f = position - base
    offsets = np.array([[k & 1, k >> 1] for k in range(CORNERS)], np.float64)
    corners = (base[..., None, :] + offsets + 0.5) / extent
    along = np.where(offsets == 1, f[..., None, :], 1.0 - f[..., None, :])
    return corners, along[..., 0] * along[..., 1]


def texel_of(uv: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) of the texel holding uv (..., 2), wrapping (btf_texture.glsl's btf_texel)."""
    f = np.mod(np.asarray(uv, np.float64), 1.0)
    cols = np.clip(np.floor(f[..., 0] * size[0]).astype(int), 0, size[0] - 1)
    rows = np.clip(np.floor((1.0 - f[..., 1]) * size[1]).astype(int), 0, size[1] - 1)
    return rows, cols
