"""btfcl's batched Levenberg-Marquardt against scipy.optimize.least_squares at its best: MINPACK's
lmder with the analytic Jacobian of the same reduced LAF model, the same tolerances and
iteration cap, a residual that computes values only; speed compared per core, and each
solver's costs against the best known for the texels (:func:`lobe_search.reference_costs`)
beside its eps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from benchmarks.common import timed
from benchmarks.lobe_search import REFERENCE_STARTS, WITHIN, reference_costs
from btfcl.compute.device import get_device
from btfcl.compute.lm import LmOptions, LmResult
from btfcl.core.precision import as_stored
from btfcl.models.fitter import planar_tile
from btfcl.models.laf import NESTED_SEEDS, START_ITERATIONS, LafSolver, theta_slots
from btfcl.models.lobe_fit import best_of, luminance, normalisation, starting_lobes
from btfcl.models.lobe_reference import lobes as lobes_and_derivatives
from btfcl.models.lobes import exponent, lafortune
from btfcl.synth.render import synthesize

STARTS = 3             # btfcl's default, and scipy's starts
BEST_STARTS = 32       # btfcl's best setting in the search table (benchmarks/lobe_search.py)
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


def scipy_fit(y: np.ndarray, geometry: np.ndarray, start: np.ndarray) -> tuple[float, np.ndarray]:
    """MINPACK's final cost (sum of squared residuals) and theta (4K,) from ``start``, with
    btfcl's tolerances and at most LONG.max_iterations evaluations of the residual."""
    problem = ReducedLaf(y, geometry)
    solution = least_squares(problem.residual, start.astype(np.float64), jac=problem.jacobian,
                             method="lm", ftol=LONG.ftol, xtol=LONG.xtol, gtol=LONG.gtol,
                             max_nfev=LONG.max_iterations)
    return float(solution.fun @ solution.fun), solution.x


def _scipy_best(y: np.ndarray, geometry: np.ndarray, chosen: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """scipy's best of STARTS for each chosen texel (column of y (S, N)): costs (m,) and
    theta (m, 4K)."""
    starts_of = [starting_lobes(y[:, chosen], geometry, 2, j) for j in range(STARTS)]
    costs = np.full(len(chosen), np.inf)
    theta = np.zeros((len(chosen), starts_of[0].shape[1]))
    for starts in starts_of:
        for row, texel in enumerate(chosen):
            cost, x = scipy_fit(y[:, texel], geometry, starts[row])
            if cost < costs[row]:
                costs[row], theta[row] = cost, x
    return costs, theta


def _nested(fitter: LafSolver, y: np.ndarray) -> LmResult:
    """``btfcl fit --model laf``'s luminance fit: one lobe, then two nested on it."""
    return fitter.luminance_fit(y, fitter.fewer.luminance_fit(y).theta)


def _all_starts(fitter: LafSolver, y: np.ndarray) -> LmResult:
    """btfcl with every start run to convergence on all samples and the best kept: scipy's
    protocol."""
    zeros = np.zeros(y.shape[1], np.float32)
    return best_of([fitter.solver.solve(y, fitter.geometry, zeros,
                                        starting_lobes(y, fitter.geometry, 2, j), LONG)
                    for j in range(STARTS)])


def _eps(fitter: LafSolver, planar: np.ndarray, theta: np.ndarray) -> float:
    """Mean eps (float) of the LAF fit of planar texels (V, L, 3, m) with lobes theta
    (m, 8) and their least-squares albedos."""
    lobes = fitter.view_lobes(as_stored(theta_slots(theta), "float"))
    data = fitter.kernels.upload(np.ascontiguousarray(planar))
    rho = fitter.albedos(data, lobes)
    nv, nl, _, m = planar.shape
    eps, _ = fitter.kernels.errors(data, lobes, np.broadcast_to(rho[..., 0].T, (nv, 3, m)),
                                   np.broadcast_to(rho[..., 1].T, (nv, 3, m)), fitter.lights)
    return float(eps.sum(0).mean() / (nv * nl))


def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines of the comparison with scipy."""
    materials = ["stone"] if quick else ["fabric", "stone", "metal", "leather"]
    size, sample = (16, 8) if quick else (32, 32)
    cores = get_device().info.compute_units
    lines = [f"## Levenberg-Marquardt against scipy ({size}² texels, LAF 2 lobes, luminance)",
             "", "`scipy.optimize.least_squares(method='lm')` (MINPACK's lmder, one core) with "
             "the analytic Jacobian of the model btfcl fits (luminance normalised per texel, "
             "the diffuse term solved in closed form inside the residual, whose Jacobian is "
             "projected accordingly), a residual that computes values only, btfcl's "
             f"tolerances (ftol = xtol = gtol = {LONG.ftol:g}) and at most "
             f"{LONG.max_iterations} evaluations, from each of {STARTS} starting lobe sets, "
             "the best kept (`benchmarks/lm_baseline.py`). btfcl (OpenCL, float32, "
             f"{cores} compute units) on the same data in three ways: *default* is "
             "`btfcl fit --model laf`'s luminance fit (one lobe from "
             f"{STARTS} starts, then two from {STARTS} starts and from the one-lobe fit with "
             f"each of up to {NESTED_SEEDS} seed lobes added, each start run "
             f"{START_ITERATIONS} iterations on a "
             "third of the samples, the best continued to at most "
             f"{LmOptions().max_iterations} iterations); *--starts {BEST_STARTS}* the same "
             "with btfcl's best setting in "
             f"the search table below; *{STARTS} starts to convergence* runs scipy's "
             "starts, each to convergence on all samples under scipy's stopping rule "
             "above. Time per texel and core: btfcl's wall time over all "
             f"{size}² texels at once (steady state) times its {cores} cores, scipy's over "
             f"{sample} random texels on which the costs are compared. *Best known*: the "
             f"share of those texels whose cost is within {WITHIN:g} (relative) of the "
             f"lowest known for the texel, from any solver here and from {REFERENCE_STARTS} "
             "diverse starts run to convergence by the float64 reference (as in the search "
             "table). *eps*: the mean eps of those texels (float32, the albedos solved by "
             "least squares for each solver's lobes). Both solvers find local minima of a "
             "multimodal problem, and from the same start they can end in different ones.",
             "", "| material | solver | ms/texel/core | speed-up over scipy | within "
             f"{WITHIN:g} of the best known | eps |",
             "|---|---|---|---|---|---|"]
    device = get_device()
    rng = np.random.default_rng(0)
    for name in materials:
        btf = synthesize(name, size)
        fitter = LafSolver(btf.views, btf.lights, 2, STARTS, LmOptions(), device)
        best_fitter = LafSolver(btf.views, btf.lights, 2, BEST_STARTS, LmOptions(), device)
        planar = planar_tile(btf.to_array(), 16)[..., : size * size]
        y = luminance(planar).reshape(len(btf.views) * len(btf.lights), -1)
        y = y / normalisation(y, fitter.geometry)
        _nested(fitter, y[:, :16])                              # programs built, warm
        chosen = rng.choice(size * size, sample, replace=False)
        runs = {"btfcl default": timed(_nested, fitter, y),
                f"btfcl --starts {BEST_STARTS}": timed(_nested, best_fitter, y),
                f"btfcl {STARTS} starts to convergence": timed(_all_starts, fitter, y)}
        (scipy_costs, scipy_theta), scipy_s = timed(_scipy_best, y, fitter.geometry, chosen)
        scipy_rate = scipy_s / sample
        rows = {label: (result.cost[chosen], result.theta[chosen], seconds * cores / size**2)
                for label, (result, seconds) in runs.items()}
        rows[f"scipy, {STARTS} starts"] = (scipy_costs, scipy_theta, scipy_rate)
        reference = reference_costs(y[:, chosen], fitter.geometry, rng)
        best = np.fmin.reduce([reference, *(costs for costs, _, _ in rows.values())])
        for label, (costs, theta, rate) in rows.items():
            share = np.mean(costs <= best * (1 + WITHIN))
            eps = _eps(fitter, planar[..., chosen], theta)
            lines.append(f"| {name} | {label} | {1e3 * rate:.2f} | {scipy_rate / rate:.0f} | "
                         f"{100 * share:.1f}% | {eps:.5f} |")
        lines.append(f"| {name} | float64 reference, {REFERENCE_STARTS} diverse starts | | | "
                     f"{100 * np.mean(reference <= best * (1 + WITHIN)):.1f}% | |")
    return [*lines, ""]
