"""NumPy float64 reference of local PCA, written apart from :mod:`btfcl.models.lpca` (it
imports nothing from it): the generalized Lloyd algorithm of Mueller et al. with btfcl's
seeding, every step computed directly.

- Seeding: greedy k-means++ (the first seed uniform, then per seed 2 + ln K candidates drawn
  in proportion to the squared distance to the nearest seed, the one lowering the total
  most kept), k-means from those seeds, ``restarts`` times; the partition whose clusters'
  exact PCA leaves the least error wins. It draws from the generator as btfcl does, so
  that the same generator gives both the same seeds.
- Lloyd: each texel to the cluster of least reconstruction error (lowest index on ties);
  each cluster's mean and exact principal subspace (SVD) from its texels; an empty cluster
  re-seeded at the worst-fit texel not yet used, with that texel's cluster's subspace.

btfcl updates a subspace by one subspace iteration per Lloyd step instead of the SVD, so
from the same seeds its error is at least this reference's up to float32 rounding.
"""

from __future__ import annotations

import numpy as np

KMEANS_ITERATIONS = 30


def assign(x: np.ndarray, means: np.ndarray,
           bases: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cluster (n,), squared error (n,) and coefficients (n, C) of rows x (n, D) for means
    (K, D) and orthonormal bases (K, D, C): the smallest error, the lowest index on ties."""
    # with orthonormal bases the residual's square is |x - mu|^2 - |coefficients|^2
    distances = squared_distances(x, means)                                   # (n, K)
    coefficients = (np.matmul(x[None], bases)
                    - np.matmul(means[:, None, :], bases))                    # (K, n, C)
    errors = np.maximum(distances - np.sum(coefficients**2, axis=2).T, 0.0)
    cluster = errors.argmin(axis=1)
    rows = np.arange(len(x))
    return cluster, errors[rows, cluster], coefficients[cluster, rows]


def squared_distances(x: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """|x_i - c_j|^2 (n, K) in float64, clamped at 0."""
    cross = x @ centres.T
    return np.maximum(np.sum(x * x, axis=1)[:, None] - 2.0 * cross
                      + np.sum(centres * centres, axis=1)[None, :], 0.0)


def greedy_seeds(x: np.ndarray, clusters: int, rng: np.random.Generator) -> np.ndarray:
    """Indices (K,) of the greedy k-means++ seeds of rows x (n, D)."""
    trials = 2 + int(np.log(clusters))
    seeds = [int(rng.integers(len(x)))]
    nearest = squared_distances(x, x[seeds])[:, 0]
    while len(seeds) < clusters:
        total = nearest.sum()
        if total <= 0:                # every texel on a seed already
            seeds.append(int(rng.integers(len(x))))
            continue
        candidates = rng.choice(len(x), trials, p=nearest / total)
        options = np.minimum(nearest[:, None], squared_distances(x, x[candidates]))
        best = int(options.sum(axis=0).argmin())
        seeds.append(int(candidates[best]))
        nearest = options[:, best]
    return np.array(seeds)


def kmeans_labels(x: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """k-means from ``centres`` until no label changes (at most KMEANS_ITERATIONS
    assignments); an empty cluster keeps its centre."""
    centres = centres.copy()
    labels = None
    for _ in range(KMEANS_ITERATIONS):
        new = squared_distances(x, centres).argmin(axis=1)
        if labels is not None and np.array_equal(new, labels):
            break
        labels = new
        for k in range(len(centres)):
            if np.any(labels == k):
                centres[k] = x[labels == k].mean(axis=0)
    return labels


def principal_subspace(centred: np.ndarray, components: int,
                       previous: np.ndarray | None = None) -> np.ndarray:
    """The leading principal axes (D, C) of centred rows (n, D) by SVD; where the rows span
    fewer than C directions, completed from ``previous`` (else the coordinate axes),
    orthogonalised against them."""
    _, singular, vt = np.linalg.svd(centred, full_matrices=False)
    rank = int(np.sum(singular > 1e-12 * max(singular.max(initial=0.0), 1e-300)))
    axes = vt[:min(rank, components)].T
    if axes.shape[1] == components:
        return axes
    d = centred.shape[1]
    fill = previous if previous is not None else np.eye(d, min(d, 2 * components))
    for column in fill.T:
        if axes.shape[1] == components:
            break
        rest = column - axes @ (axes.T @ column)
        if np.linalg.norm(rest) > 1e-8:
            axes = np.column_stack([axes, rest / np.linalg.norm(rest)])
    return axes


def seeded_clusters(x: np.ndarray, clusters: int, components: int, rng: np.random.Generator,
                    restarts: int) -> tuple[np.ndarray, np.ndarray]:
    """Means (K, D) and bases (K, D, C) of the best of ``restarts`` seeded k-means
    partitions; a cluster left empty gets a random texel and random axes."""
    best, best_residual = None, np.inf
    for _ in range(restarts):
        labels = kmeans_labels(x, x[greedy_seeds(x, clusters, rng)])
        residual = 0.0
        for k in np.unique(labels):
            centred = x[labels == k] - x[labels == k].mean(axis=0)
            singular = np.linalg.svd(centred, compute_uv=False)
            residual += float(np.sum(singular[components:] ** 2))
        if residual < best_residual:
            best, best_residual = labels, residual
    means = x[rng.integers(len(x), size=clusters)].copy()
    bases = np.stack([np.linalg.qr(rng.normal(size=(x.shape[1], components)))[0]
                      for _ in range(clusters)])
    for k in np.unique(best):
        members = x[best == k]
        means[k] = members.mean(axis=0)
        bases[k] = principal_subspace(members - means[k], components)
    return means, bases


def fit(x: np.ndarray, clusters: int, components: int, iterations: int = 30,
        tolerance: float = 1e-4, rng: np.random.Generator | None = None,
        restarts: int = 4) -> tuple[np.ndarray, np.ndarray, list]:
    """Lloyd's algorithm on rows x (n, D), centred by the caller. Returns the means (K, D),
    bases (K, D, C) and the mean squared error after each assignment."""
    x = np.asarray(x, dtype=np.float64)
    means, bases = seeded_clusters(x, clusters, components, rng or np.random.default_rng(0),
                                   restarts)
    history = []
    for _ in range(iterations):
        cluster, errors, _ = assign(x, means, bases)
        history.append(float(errors.mean()))
        if len(history) > 1 and abs(history[-2] - history[-1]) <= tolerance * history[-2]:
            break
        worst = iter(np.argsort(-errors, kind="stable"))
        for k in range(clusters):
            members = x[cluster == k]
            if len(members) == 0:
                texel = next(worst)
                means[k], bases[k] = x[texel], bases[cluster[texel]]
                continue
            means[k] = members.mean(axis=0)
            bases[k] = principal_subspace(members - means[k], components, bases[k])
    return means, bases, history
