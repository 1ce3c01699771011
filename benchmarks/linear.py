"""Linear-model benchmarks: PCA and LPCA fit time, memory and error at the paper's settings,
and their accuracy against float64 references and a k-means baseline."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.common import fit_flags, run_measured, timed
from btfcl.models import fit_model, lpca, lpca_reference, pca_reference
from btfcl.models.lpca import KMEANS_RESTARTS
from btfcl.synth.render import synthesize

PAPER_TIME = {"pca": "a few minutes", "lpca": "one to two hours"}


def _fit_table(size: int) -> list[str]:
    lines = [f"## PCA and LPCA at the paper's settings ({size}² texels, UBO2003)", "",
             f"Stone, {size}² texels, 81 x 81 directions ({81 * 81 * size * size:.3g} samples),"
             " streamed from a chunked store; each fit in its own process (`btfcl fit`), peak "
             "memory of that process.", "",
             "| model | fit s | peak GiB | eps avg / min / max | values/texel (paper rule) | "
             "bytes/texel (paper) | stored MiB | paper (2003 hardware) |",
             "|---|---|---|---|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as scratch:
        store = str(Path(scratch) / "stone.zarr")
        _, synth_s, _, _ = run_measured(["synth", "stone", "-o", store, "--size", str(size)])
        for model, options in (("pca", {"components": 16}),
                               ("lpca", {"clusters": 32, "components": 8})):
            output = str(Path(scratch) / model)
            text, seconds, _, peak = run_measured(["fit", store, "--model", model, "-o", output,
                                                "--json", *fit_flags(model, options)])
            summary = json.loads(text)
            lines.append(
                f"| {model.upper()} {'16' if model == 'pca' else '32 x 8'} | {seconds:.1f} | "
                f"{peak:.2f} | {summary['eps_avg']:.4f} / {summary['eps_min']:.4f} / "
                f"{summary['eps_max']:.4f} | {summary['paper_values_per_texel']:.1f} | "
                f"{summary['paper_bytes_per_texel']:.1f} | "
                f"{summary['stored_bytes'] / 2**20:.0f} | {PAPER_TIME[model]} |")
            phases = ", ".join(f"{k} {v:.1f} s" for k, v in summary["phases"].items())
            lines.append(f"|  ↳ phases | {phases} | | | | | | |")
    lines += ["", f"(Rendering the material took {synth_s:.1f} s.)", ""]
    return lines


def _pca_accuracy(materials: list[str], size: int) -> list[str]:
    lines = [f"## PCA against the optimum ({size}² texels, 16 components)", "",
             "eps of `btfcl fit --model pca` (float32 OpenCL, exported textures as written) "
             "against a float64 truncated SVD of each view (mean kept) on the same data.", "",
             "| material | btfcl eps avg | SVD eps avg | ratio | fit s | SVD s |",
             "|---|---|---|---|---|---|"]
    for name in materials:
        btf = synthesize(name, size)
        output, fit_s = timed(fit_model, "pca", btf, components=16)
        data = btf.to_array().astype(np.float64)
        model, svd_s = timed(pca_reference.fit, data, 16)
        optimum = np.linalg.norm(pca_reference.reconstruct(*model, data.shape) - data,
                                 axis=-1).mean()
        eps = output.manifest["fit"]["eps_avg"]
        lines.append(f"| {name} | {eps:.5f} | {optimum:.5f} | {eps / optimum:.4f} | "
                     f"{fit_s:.1f} | {svd_s:.1f} |")
    return [*lines, ""]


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
    """Markdown lines (for a page in the folder ``pages``) of the linear-model benchmarks."""
    materials = ["stone"] if quick else ["fabric", "stone", "metal", "leather"]
    return [*_fit_table(32 if quick else 256), *_pca_accuracy(materials, 32 if quick else 64),
            *_lpca_accuracy(materials, 32 if quick else 64, 512 if quick else 2048, 32, 8)]
