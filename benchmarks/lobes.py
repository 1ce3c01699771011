"""Lobe-model benchmarks: LAF, SLAF and RF fit time, memory and error at the paper's settings,
and btfcl's batched Levenberg-Marquardt against scipy.optimize.least_squares."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from benchmarks.common import fit_flags, run_measured, timed
from btfcl.cli.summary import format_lm
from btfcl.compute.device import get_device
from btfcl.compute.lm import LmOptions
from btfcl.models.fitter import planar_tile
from btfcl.models.laf import START_ITERATIONS, LafSolver
from btfcl.models.lobe_fit import best_of, luminance, normalisation, starting_lobes
from btfcl.models.lobe_reference import LafLuminance
from btfcl.synth.render import synthesize

PAPER_TIME = "several hours"
GOALS = {"laf": 300, "slaf": 600, "rf": 600}      # seconds on these 2-core machines


def _fit_table(size: int) -> list[str]:
    lines = [f"## LAF, SLAF and RF at the paper's settings ({size}² texels, UBO2003, 2 lobes)",
             "", f"Stone, {size}² texels, 81 x 81 directions, streamed from a chunked store; "
             "each fit in its own process (`btfcl fit --model M --lobes 2`, defaults otherwise: "
             "3 starts, at most 50 LM iterations), peak memory of that process. SLAF and RF "
             "include the LAF fit they start from.", "",
             "| model | fit s | goal s | peak GiB | eps avg / min / max | values/texel (paper "
             "rule) | bytes/texel (paper) | stored MiB | paper (2003 hardware) |",
             "|---|---|---|---|---|---|---|---|---|"]
    notes = []
    with tempfile.TemporaryDirectory() as scratch:
        store = str(Path(scratch) / "stone.zarr")
        run_measured(["synth", "stone", "-o", store, "--size", str(size)])
        for model in ("laf", "slaf", "rf"):
            output = str(Path(scratch) / model)
            text, seconds, _, peak = run_measured(["fit", store, "--model", model, "-o", output,
                                                *fit_flags(model, {"lobes": 2}), "--json"])
            summary = json.loads(text)
            lines.append(
                f"| {model.upper()} | {seconds:.1f} | {GOALS[model]} | {peak:.2f} | "
                f"{summary['eps_avg']:.4f} / {summary['eps_min']:.4f} / "
                f"{summary['eps_max']:.4f} | {summary['paper_values_per_texel']:.0f} | "
                f"{summary['paper_bytes_per_texel']:.0f} | "
                f"{summary['stored_bytes'] / 2**20:.0f} | {PAPER_TIME} |")
            notes.append(f"- {model.upper()}: " + format_lm(summary["lm"]).replace("\n", "; "))
    return [*lines, "", "Levenberg-Marquardt problems (LAF, SLAF: one per texel; RF: one per "
            "texel and view):", "", *notes, ""]


def _scipy_cost(y: np.ndarray, geometry: np.ndarray, start: np.ndarray) -> float:
    """scipy's MINPACK LM (2-point Jacobian, default tolerances) on the same reduced model:
    the diffuse luminance solved in closed form inside the residual."""
    model = LafLuminance(geometry, np.zeros(1))

    def residual(theta: np.ndarray) -> np.ndarray:
        a, b, _ = model.parts(theta[None])
        c = max(0.0, float(a[0] @ (y - b[0])) / float(a[0] @ a[0]))
        return y - c * a[0] - b[0]

    solution = least_squares(residual, start, method="lm")
    return float(solution.fun @ solution.fun)


def _scipy_costs(y: np.ndarray, geometry: np.ndarray, theta: np.ndarray,
                 chosen: np.ndarray) -> list[float]:
    """scipy's final cost for each chosen texel (column of y (S, N)) from its start theta."""
    return [_scipy_cost(y[:, i].astype(np.float64), geometry, theta[i]) for i in chosen]


def _all_starts(fitter: LafSolver, y: np.ndarray, starts: int,
                options: LmOptions) -> np.ndarray:
    """btfcl's final costs (N,) with every start run to convergence on all samples and the
    best kept: the protocol scipy gets."""
    zeros = np.zeros(y.shape[1], np.float32)
    return best_of([fitter.solver.solve(y, fitter.geometry, zeros,
                                        starting_lobes(y, fitter.geometry, 2, j), options)
                    for j in range(starts)]).cost


def _scipy_comparison(materials: list[str], size: int, sample: int) -> list[str]:
    starts, long = 3, LmOptions(max_iterations=200)
    lines = [f"## Levenberg-Marquardt against scipy ({size}² texels, LAF 2 lobes, luminance)",
             "", "`scipy.optimize.least_squares(method='lm')` (MINPACK, 2-point numerical "
             f"Jacobian, default tolerances, one process) runs to convergence from each of "
             f"{starts} starting lobe sets, the best kept, on the model btfcl fits (luminance "
             "normalised per texel, diffuse term solved in closed form inside the residual). "
             "btfcl (OpenCL, float32) on the same data from the same starts in two ways: "
             f"*pipeline* is `btfcl fit --model laf`'s luminance fit ({START_ITERATIONS} "
             "iterations per start on a third of the samples, the best continued to at most "
             f"{LmOptions().max_iterations} iterations); *all starts* runs every start to "
             f"convergence on all samples (at most {long.max_iterations} iterations), as scipy "
             f"does. Time per texel: btfcl over all {size}² texels at once (steady state), "
             f"scipy over {sample} random texels on which the costs are compared. A share is "
             "the fraction of those texels where btfcl's cost is at most scipy's times "
             "(1 + 1e-3); *lower* the fraction where it is below scipy's divided by "
             "(1 + 1e-3). Both solvers find local minima of a multimodal problem, and from "
             "the same start they can end in different ones, either way.", "",
             "| material | scipy s/texel | pipeline ms/texel | speed-up | pipeline share | "
             "all starts ms/texel | speed-up | all starts share | all starts lower | median, "
             "worst (all starts - scipy) / scipy |", "|---|---|---|---|---|---|---|---|---|---|"]
    device = get_device()
    rng = np.random.default_rng(0)
    for name in materials:
        btf = synthesize(name, size)
        fitter = LafSolver(btf.views, btf.lights, 2, starts, LmOptions(), device)
        planar = planar_tile(btf.to_array(), 16)[..., : size * size]
        y = luminance(planar).reshape(len(btf.views) * len(btf.lights), -1)
        y = y / normalisation(y, fitter.geometry)
        fitter.luminance_fit(y[:, :16])                         # programs built, warm
        pipeline, pipeline_s = timed(fitter.luminance_fit, y)
        full, full_s = timed(_all_starts, fitter, y, starts, long)
        chosen = rng.choice(size * size, sample, replace=False)
        scipy_costs, scipy_s = [], 0.0
        for j in range(starts):
            theta = starting_lobes(y, fitter.geometry, 2, j)
            costs, spent = timed(_scipy_costs, y, fitter.geometry, theta, chosen)
            scipy_costs.append(costs)
            scipy_s += spent
        best = np.min(scipy_costs, axis=0)
        theirs = scipy_s / sample
        shares, rates = [], []
        for costs, seconds in ((pipeline.cost, pipeline_s), (full, full_s)):
            relative = (costs[chosen] - best) / best
            shares.append(f"{100 * np.mean(relative <= 1e-3):.1f}%")
            rates.append(seconds / (size * size))
        lower = np.mean(full[chosen] * (1 + 1e-3) < best)
        lines.append(f"| {name} | {theirs:.3f} | {1e3 * rates[0]:.2f} | "
                     f"{theirs / rates[0]:.0f} | {shares[0]} | {1e3 * rates[1]:.2f} | "
                     f"{theirs / rates[1]:.0f} | {shares[1]} | {100 * lower:.1f}% | "
                     f"{np.median(relative):.1e}, {relative.max():.1e} |")
    return [*lines, ""]


def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines (for a page in the folder ``pages``) of the lobe-model benchmarks."""
    materials = ["stone"] if quick else ["fabric", "stone", "metal", "leather"]
    return [*_fit_table(32 if quick else 256),
            *_scipy_comparison(materials, 32, 8 if quick else 32)]
