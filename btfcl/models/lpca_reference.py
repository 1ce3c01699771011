"""NumPy float64 reference of local PCA: the same generalized Lloyd algorithm as
``btfcl.models.lpca`` (same seeding, update and re-seeding), with every assignment and
projection computed in float64 on the host."""

from __future__ import annotations

import numpy as np

from btfcl.models.lpca import initial_clusters, update


def assign(x: np.ndarray, means: np.ndarray,
           bases: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cluster (n,), squared error (n,) and coefficients (n, C) of rows x (n, D) for means
    (K, D) and orthonormal bases (K, D, C): the smallest error, the lowest index on ties."""
    errors = np.empty((len(x), len(means)))
    coefficients = np.empty((len(means), len(x), bases.shape[2]))
    for k in range(len(means)):
        centred = x - means[k]
        coefficients[k] = centred @ bases[k]
        errors[:, k] = np.einsum("nd,nd->n", centred, centred) \
            - np.einsum("nc,nc->n", coefficients[k], coefficients[k])
    cluster = errors.argmin(axis=1)
    rows = np.arange(len(x))
    return cluster, np.maximum(errors[rows, cluster], 0.0), coefficients[cluster, rows]


def fit(x: np.ndarray, clusters: int, components: int, iterations: int = 30,
        tolerance: float = 1e-4,
        rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray, list]:
    """Lloyd's algorithm on rows x (n, D), centred by the caller. Returns the means (K, D),
    bases (K, D, C) and the mean squared error after each assignment."""
    x = np.asarray(x, dtype=np.float64)
    means, bases = initial_clusters(x, clusters, components, rng or np.random.default_rng(0))
    history = []
    for _ in range(iterations):
        cluster, errors, _ = assign(x, means, bases)
        history.append(float(errors.mean()))
        if len(history) > 1 and abs(history[-2] - history[-1]) <= tolerance * history[-2]:
            break
        update(x, cluster, errors, means, bases)
    return means, bases, history
