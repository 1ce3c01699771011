"""Linear-model benchmarks: PCA and LPCA fit time, memory and error at the paper's settings,
and their accuracy against float64 references and a k-means baseline."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.common import fit_flags, run_measured, timed
from btfcl.models import fit_model, pca_reference
from btfcl.synth.render import synthesize

PAPER_TIME = {"pca": "a few minutes", "lpca": "one to two hours"}
# seconds on these 2-core machines (docs/benchmarks.md, "The speed goals against what bounds
# them"): each fit, and `btfcl eval` of a fit against the material
GOALS = {"pca": 20, "lpca": 120}
EVAL_GOAL = 10


def _fit_table(size: int, evaluated: tuple[str, ...]) -> list[str]:
    lines = [f"## PCA and LPCA at the paper's settings ({size}² texels, UBO2003)", "",
             f"Stone, {size}² texels, 81 x 81 directions ({81 * 81 * size * size:.3g} samples),"
             " streamed from a chunked store; each fit in its own process (`btfcl fit`), peak "
             "memory of that process; *CPU s*: its user and system seconds (two busy cores "
             "give twice the wall time).", "",
             "| model | fit s | goal s | CPU s | peak GiB | eps avg / min / max | values/texel "
             "(paper rule) | bytes/texel (paper) | stored MiB | paper (2003 hardware) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    evaluations = []
    with tempfile.TemporaryDirectory() as scratch:
        store = str(Path(scratch) / "stone.zarr")
        synth_s = run_measured(["synth", "stone", "-o", store, "--size", str(size)]).seconds
        gib = 81 * 81 * size * size * 3 * 4 / 2**30
        for model, options in (("pca", {"components": 16}),
                               ("lpca", {"clusters": 32, "components": 8})):
            output = str(Path(scratch) / model)
            text, seconds, cpu, peak = run_measured(["fit", store, "--model", model, "-o",
                                                     output, "--json",
                                                     *fit_flags(model, options)])
            summary = json.loads(text)
            label = f"{model.upper()} {'16' if model == 'pca' else '32 x 8'}"
            lines.append(
                f"| {label} | {seconds:.1f} | {GOALS[model]} | {cpu:.1f} | "
                f"{peak:.2f} | {summary['eps_avg']:.4f} / {summary['eps_min']:.4f} / "
                f"{summary['eps_max']:.4f} | {summary['paper_values_per_texel']:.1f} | "
                f"{summary['paper_bytes_per_texel']:.1f} | "
                f"{summary['stored_bytes'] / 2**20:.0f} | {PAPER_TIME[model]} |")
            phases = ", ".join(f"{k} {v:.1f} s" for k, v in summary["phases"].items())
            lines.append(f"|  ↳ phases | {phases} | | | | | | | | |")
            if model in evaluated:
                run = run_measured(["eval", output, store, "--json"])
                evaluations.append(f"| {label} | {run.seconds:.1f} | {EVAL_GOAL} | "
                                   f"{run.cpu_seconds:.1f} | {gib / run.seconds:.2f} | "
                                   f"{run.peak_gib:.2f} |")
    return [*lines, "", f"(Rendering the material took {synth_s:.1f} s.)", "",
            f"## Evaluating the fits ({size}² texels)", "",
            "`btfcl eval FIT STORE` of each fit above against the material (its own process: "
            "eps, RMSE, PSNR, and CIEDE2000 on its documented sample); *GiB/s*: the "
            "material's float32 bytes over the wall time (the fit is decoded by the NumPy "
            "reference decoder as the material is read, in float32 like the data: "
            "`btfcl.models.decoder.computing_dtype`).", "",
            "| fit | eval s | goal s | CPU s | GiB/s | peak GiB |", "|---|---|---|---|---|---|",
            *evaluations, ""]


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


def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines (for a page in the folder ``pages``) of the linear-model benchmarks."""
    materials = ["stone"] if quick else ["fabric", "stone", "metal", "leather"]
    evaluated = ("pca",) if quick else ("pca", "lpca")      # the goals table needs PCA's
    return [*_fit_table(32 if quick else 256, evaluated),
            *_pca_accuracy(materials, 32 if quick else 64)]
