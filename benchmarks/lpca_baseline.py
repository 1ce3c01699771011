"""LPCA against references at their best: an independent float64 implementation of the
generalized Lloyd algorithm from the same seeds, and scikit-learn's k-means with as many
restarts as btfcl's seeding followed by a PCA per cluster."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmarks.common import timed
from btfcl.models import fit_model, lpca, lpca_reference
from btfcl.models.lpca import KMEANS_RESTARTS
from btfcl.synth.render import synthesize


def _kmeans_pca(x: np.ndarray, clusters: int, components: int, seed: int) -> float:
    """Mean squared error of scikit-learn's KMeans (k-means++ seeding, the best of as many
    runs as btfcl's seeding makes) followed by scikit-learn's PCA in each cluster."""
    from sklearn.cluster import KMeans
    from sklearn.decomposition import PCA

    labels = KMeans(clusters, init="k-means++", n_init=KMEANS_RESTARTS,
                    random_state=seed).fit_predict(x)
    error = 0.0
    for k in range(clusters):
        members = x[labels == k]
        if len(members) == 0:
            continue
        keep = min(components, len(members))
        model = PCA(keep, svd_solver="full").fit(members)
        error += float(np.sum((model.inverse_transform(model.transform(members))
                               - members) ** 2))
    return error / len(x)


def _lpca_accuracy(materials: list[str], size: int, training: int, clusters: int,
                   components: int) -> list[str]:
    lines = [f"## LPCA against a float64 Lloyd and k-means + PCA ({size}² texels, "
             f"{clusters} x {components}, {training} training texels)", "",
             "Mean squared error per texel on the training texels after the last assignment: "
             "btfcl (OpenCL assignment, float32); an independent float64 NumPy "
             "implementation of the algorithm (`btfcl.models.lpca_reference`: btfcl's seeding "
             "written anew, drawing the same seeds from the same generator, and an exact PCA "
             "per cluster in every update where btfcl takes one subspace iteration); and "
             f"scikit-learn's `KMeans` (k-means++, the best of {KMEANS_RESTARTS} runs, as "
             "many as btfcl's seeding makes) followed by scikit-learn's `PCA` in each cluster "
             "(float64).",
             "", "| material | btfcl | float64 Lloyd | k-means + PCA | btfcl / Lloyd | "
             "btfcl / k-means | btfcl s | Lloyd s |", "|---|---|---|---|---|---|---|---|"]
    for name in materials:
        btf = synthesize(name, size)
        output, fit_s = timed(fit_model, "lpca", btf, clusters=clusters, components=components,
                              training_texels=training)
        ours = output.manifest["fit"]["objective"][-1]
        rng = np.random.default_rng(0)                      # the fit's draws, replayed
        chosen = np.sort(rng.choice(size * size, training, replace=False))
        x = lpca.texel_vectors(btf.to_array())[chosen].astype(np.float64)
        x -= x.mean(axis=0)
        (_, _, history), lloyd_s = timed(lpca_reference.fit, x, clusters, components, rng=rng,
                                         restarts=KMEANS_RESTARTS)
        baseline = _kmeans_pca(x, clusters, components, seed=0)
        lines.append(f"| {name} | {ours:.4g} | {history[-1]:.4g} | {baseline:.4g} | "
                     f"{ours / history[-1]:.4f} | {ours / baseline:.4f} | {fit_s:.1f} | "
                     f"{lloyd_s:.1f} |")
    return [*lines, ""]



def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines of the LPCA comparison."""
    materials = ["stone"] if quick else ["fabric", "stone", "metal", "leather"]
    return _lpca_accuracy(materials, 32 if quick else 64, 512 if quick else 2048, 32, 8)
