"""NumPy float64 reference of per-view PCA: a truncated SVD of each view's centred
L x (H W 3) matrix, the optimum for a given number of components."""

from __future__ import annotations

import numpy as np


def fit(data: np.ndarray, components: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-view PCA of ``data`` (V, L, H, W, 3).

    Returns the mean images (V, H W 3), the orthonormal weights (V, L, C) and the
    Eigen-Textures (V, C, H W 3), so that view v is ``mean[v] + weights[v] @ textures[v]``.
    """
    nv, nl = data.shape[:2]
    x = np.asarray(data, dtype=np.float64).reshape(nv, nl, -1)
    mean = x.mean(axis=1)
    weights = np.empty((nv, nl, components))
    textures = np.empty((nv, components, x.shape[2]))
    for v in range(nv):
        u, s, vt = np.linalg.svd(x[v] - mean[v], full_matrices=False)
        weights[v] = u[:, :components]
        textures[v] = s[:components, None] * vt[:components]
    return mean, weights, textures


def reconstruct(mean: np.ndarray, weights: np.ndarray, textures: np.ndarray,
                shape: tuple[int, ...]) -> np.ndarray:
    """The BTF (V, L, H, W, 3) that a per-view PCA represents."""
    return (mean[:, None, :] + weights @ textures).reshape(shape)
