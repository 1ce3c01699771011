"""btfcl's batched Levenberg-Marquardt against scipy.optimize.least_squares at its best: MINPACK's
lmder with the analytic Jacobian of the same reduced LAF model, the same tolerances and
iteration cap, a residual that computes values only; speed compared per core."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from benchmarks.common import timed
from btfcl.compute.device import get_device
from btfcl.compute.lm import LmOptions
from btfcl.models.fitter import planar_tile
from btfcl.models.laf import START_ITERATIONS, LafSolver
from btfcl.models.lobe_fit import best_of, luminance, normalisation, starting_lobes
from btfcl.models.lobe_reference import lobes as lobes_and_derivatives
from btfcl.models.lobes import exponent, lafortune
from btfcl.synth.render import synthesize

STARTS = 3
LONG = LmOptions(max_iterations=200)    # every start to convergence, on both sides


class ReducedLaf:
    """The LAF luminance problem of one texel as btfcl solves it, in float64: Y ~ lz (c +
    sum_k s_k) with c >= 0 in closed form for each theta (variable projection). ``y`` (S,),
    ``geometry`` (S, 4): the weights w and lz of each sample."""

    def __init__(self, y: np.ndarray, geometry: np.ndarray):
        self.y = y.astype(np.float64)
        self.w = geometry[:, :3].astype(np.float64)
        self.lz = geometry[:, 3].astype(np.float64)
        self.lz2 = self.lz @ self.lz

    def _lobes(self, theta: np.ndarray) -> np.ndarray:
        total = np.zeros(len(self.w))
        for k in range(len(theta) // 4):
            total += lafortune(self.w @ theta[4 * k:4 * k + 3], exponent(theta[4 * k + 3]))
        return self.lz * total

    def _diffuse(self, b: np.ndarray) -> float:
        return max(0.0, float(self.lz @ (self.y - b)) / self.lz2)

    def residual(self, theta: np.ndarray) -> np.ndarray:
        """y - c lz - b(theta), values only."""
        b = self._lobes(theta)
        return self.y - self._diffuse(b) * self.lz - b

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        """d residual / d theta (S, 4K): -(I - lz lz^T / |lz|^2) db/dtheta where c > 0 (the
        projection of the closed-form c), -db/dtheta where c is clamped at 0."""
        s, ds = lobes_and_derivatives(theta[None], self.w)
        db = self.lz[:, None] * ds[0]
        if self._diffuse(self.lz * s[0]) > 0:
            db = db - np.outer(self.lz, self.lz @ db) / self.lz2
        return -db


def scipy_cost(y: np.ndarray, geometry: np.ndarray, start: np.ndarray) -> float:
    """MINPACK's final cost (sum of squared residuals) from ``start``, with btfcl's
    tolerances and at most LONG.max_iterations evaluations of the residual."""
    problem = ReducedLaf(y, geometry)
    solution = least_squares(problem.residual, start.astype(np.float64), jac=problem.jacobian,
                             method="lm", ftol=LONG.ftol, xtol=LONG.xtol, gtol=LONG.gtol,
                             max_nfev=LONG.max_iterations)
    return float(solution.fun @ solution.fun)


def _scipy_costs(y: np.ndarray, geometry: np.ndarray, theta: np.ndarray,
                 chosen: np.ndarray) -> list[float]:
    """scipy's final cost for each chosen texel (column of y (S, N)) from its start theta."""
    return [scipy_cost(y[:, i], geometry, theta[i]) for i in chosen]


def _all_starts(fitter: LafSolver, y: np.ndarray) -> np.ndarray:
    """btfcl's final costs (N,) with every start run to convergence on all samples and the
    best kept: scipy's protocol."""
    zeros = np.zeros(y.shape[1], np.float32)
    return best_of([fitter.solver.solve(y, fitter.geometry, zeros,
                                        starting_lobes(y, fitter.geometry, 2, j), LONG)
                    for j in range(STARTS)]).cost


def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines of the comparison with scipy."""
    materials = ["stone"] if quick else ["fabric", "stone", "metal", "leather"]
    size, sample = 32, (8 if quick else 32)
    cores = get_device().info.compute_units
    lines = [f"## Levenberg-Marquardt against scipy ({size}² texels, LAF 2 lobes, luminance)",
             "", "`scipy.optimize.least_squares(method='lm')` (MINPACK's lmder, one core) with "
             "the analytic Jacobian of the model btfcl fits (luminance normalised per texel, "
             "the diffuse term solved in closed form inside the residual, whose Jacobian is "
             "projected accordingly), a residual that computes values only, btfcl's "
             f"tolerances (ftol = xtol = gtol = {LONG.ftol:g}) and at most "
             f"{LONG.max_iterations} evaluations, from each of {STARTS} starting lobe sets, "
             "the best kept (`benchmarks/lm_baseline.py`). btfcl (OpenCL, float32, "
             f"{cores} compute units) on the same data from the same starts in two ways: "
             f"*pipeline* is `btfcl fit --model laf`'s luminance fit ({START_ITERATIONS} "
             "iterations per start on a third of the samples, the best continued to at most "
             f"{LmOptions().max_iterations} iterations); *all starts* runs every start to "
             f"convergence on all samples under scipy's stopping rule above. Time per texel "
             f"and core: btfcl's wall time over all {size}² texels at once (steady state) "
             f"times its {cores} cores, scipy's over {sample} random texels on which the "
             "costs are compared. A share is the fraction of those texels where btfcl's cost "
             "is at most scipy's times (1 + 1e-3); *lower* the fraction where it is below "
             "scipy's divided by (1 + 1e-3). Both solvers find local minima of a multimodal "
             "problem, and from the same start they can end in different ones, either way.",
             "", "| material | scipy s/texel | pipeline ms/texel/core | speed-up | pipeline "
             "share | all starts ms/texel/core | speed-up | all starts share | all starts "
             "lower | median, worst (all starts - scipy) / scipy |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    device = get_device()
    rng = np.random.default_rng(0)
    for name in materials:
        btf = synthesize(name, size)
        fitter = LafSolver(btf.views, btf.lights, 2, STARTS, LmOptions(), device)
        planar = planar_tile(btf.to_array(), 16)[..., : size * size]
        y = luminance(planar).reshape(len(btf.views) * len(btf.lights), -1)
        y = y / normalisation(y, fitter.geometry)
        fitter.luminance_fit(y[:, :16])                         # programs built, warm
        pipeline, pipeline_s = timed(fitter.luminance_fit, y)
        full, full_s = timed(_all_starts, fitter, y)
        chosen = rng.choice(size * size, sample, replace=False)
        scipy_costs, scipy_s = [], 0.0
        for j in range(STARTS):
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
            rates.append(seconds * cores / (size * size))
        lower = np.mean(full[chosen] * (1 + 1e-3) < best)
        lines.append(f"| {name} | {theirs:.3f} | {1e3 * rates[0]:.2f} | "
                     f"{theirs / rates[0]:.0f} | {shares[0]} | {1e3 * rates[1]:.2f} | "
                     f"{theirs / rates[1]:.0f} | {shares[1]} | {100 * lower:.1f}% | "
                     f"{np.median(relative):.1e}, {relative.max():.1e} |")
    return [*lines, ""]
