"""btfcl's batched Levenberg-Marquardt against scipy.optimize.least_squares at its best: MINPACK's
lmder with the analytic Jacobian of the same reduced LAF model, the same tolerances and
iteration cap, a residual that computes values only; speed compared per core, and each
solver's costs against the best known for the texels (:func:`lobe_search.reference_costs`)
beside its eps."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.optimize import least_squares

from benchmarks.common import timed
from benchmarks.lobe_search import REFERENCE_STARTS, WITHIN, reference_costs
from btfcl.compute.device import Device, get_device
from btfcl.compute.lm import LmOptions, LmResult
from btfcl.core.precision import as_stored
from btfcl.models.fitter import planar_tile
from btfcl.models.laf import (
    NESTED_SEEDS,
    START_ITERATIONS,
    LafSolution,
    LafSolver,
    theta_slots,
)
from btfcl.models.lobe_fit import (
    best_of,
    lobe_solver,
    luminance,
    normalisation,
    starting_lobes,
)
from btfcl.models.lobe_reference import lobes as lobes_and_derivatives
from btfcl.models.lobes import exponent, lafortune
from btfcl.models.rf import RfWork
from btfcl.models.slaf import SlafWork
from btfcl.synth.render import synthesize

STARTS = 3             # btfcl's default, and scipy's starts
BEST_STARTS = 32       # btfcl's best setting in the search table (benchmarks/lobe_search.py)
LONG = LmOptions(max_iterations=200)    # every start to convergence, on both sides


LobeModel = Literal["laf", "slaf", "rf"]
ViewModel = Literal["slaf", "rf"]


class ReducedLobes:
    """One problem of a lobe model's LM program (``kernels/lm_<model>.cl``, the float64
    :mod:`btfcl.models.lobe_reference`): luminance y (S,) ~ c_g A + B over each group g of
    ``group`` consecutive samples, the coefficients c_g >= 0 solved in closed form for each
    theta (variable projection) where the model has them. With the lobe term T = lz (d +
    sum_k s_k) (d the held diffuse luminance, 0 for LAF): LAF's A is lz and B is T, SLAF's
    A is T (c_g its view scales), RF's B is T without any A. ``geometry`` (S, 4): the
    weights w and lz of each sample."""

    def __init__(self, model: LobeModel, y: np.ndarray, geometry: np.ndarray,
                 held: float = 0.0, group: int | None = None):
        if model not in ("laf", "slaf", "rf"):
            raise ValueError(f"no reduced problem for model {model!r}")
        self.model, self.held = model, float(held)
        self.y = y.astype(np.float64)
        self.w = geometry[:, :3].astype(np.float64)
        self.lz = geometry[:, 3].astype(np.float64)
        self.group = group or len(y)

    def _term(self, theta: np.ndarray) -> np.ndarray:
        """T (S,), values only."""
        total = self.held
        for k in range(len(theta) // 4):
            total = total + lafortune(self.w @ theta[4 * k:4 * k + 3],
                                      exponent(theta[4 * k + 3]))
        return self.lz * total

    def _parts(self, term: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """A (None for RF) and B (S,) of the lobe term."""
        if self.model == "slaf":
            return term, np.zeros_like(term)
        return (self.lz if self.model == "laf" else None), term

    def _coefficients(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """c_g >= 0 (G,) minimising the cost for A and B."""
        a, r = a.reshape(-1, self.group), (self.y - b).reshape(-1, self.group)
        aa = (a * a).sum(1)
        return np.maximum(np.divide((a * r).sum(1), aa, out=np.zeros_like(aa),
                                    where=aa > 0), 0.0)

    def residual(self, theta: np.ndarray) -> np.ndarray:
        """y - c A - B (S,), values only."""
        a, b = self._parts(self._term(theta))
        if a is None:
            return self.y - b
        return self.y - np.repeat(self._coefficients(a, b), self.group) * a - b

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        """d residual / d theta (S, 4K), exactly, c_g(theta) included: from c_g |A_g|^2 =
        <A_g, y_g - B_g>, dc_g = (<dA_g, y_g - B_g> - <A_g, dB_g> - 2 c_g <A_g, dA_g>) /
        |A_g|^2 where c_g > 0, and 0 where it is clamped."""
        s, ds = lobes_and_derivatives(theta[None], self.w)
        dterm = self.lz[:, None] * ds[0]                                   # (S, P)
        a, b = self._parts(self.lz * (self.held + s[0]))
        if a is None:
            return -dterm
        da, db = (dterm, np.zeros_like(dterm)) if self.model == "slaf" else \
            (np.zeros_like(dterm), dterm)
        c = self._coefficients(a, b)
        groups, size = len(c), self.group
        ag, rg = a.reshape(groups, size), (self.y - b).reshape(groups, size)
        dag, dbg = da.reshape(groups, size, -1), db.reshape(groups, size, -1)
        aa = (ag * ag).sum(1)
        dc = (np.einsum("gsp,gs->gp", dag, rg) - np.einsum("gs,gsp->gp", ag, dbg)
              - 2 * c[:, None] * np.einsum("gs,gsp->gp", ag, dag))
        dc = np.where((c > 0)[:, None], dc / np.where(aa > 0, aa, 1.0)[:, None], 0.0)
        return -(ag[..., None] * dc[:, None] + c[:, None, None] * dag + dbg).reshape(
            len(self.y), -1)


def scipy_fit(problem: ReducedLobes, start: np.ndarray) -> tuple[float, np.ndarray]:
    """MINPACK's final cost (sum of squared residuals) and theta (4K,) of ``problem`` from
    ``start``, with btfcl's tolerances and at most LONG.max_iterations evaluations of the
    residual."""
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
            cost, x = scipy_fit(ReducedLobes("laf", y[:, texel], geometry), starts[row])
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


@dataclass
class ViewProblems:
    """SLAF's or RF's LM problems of a tile, as its fit poses them from the tile's LAF
    solution: btfcl's ``solve`` arguments (y (S, N), geometry (S, 4), held (N,), start
    (N, 4K); problems along columns), SLAF's guess of the view scales (N, V) (None for RF)
    and, per problem, the float64 :class:`ReducedLobes`."""

    arguments: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    linear: np.ndarray | None
    problem: Callable[[int], ReducedLobes]


def view_problems(model: ViewModel, fitter: LafSolver, planar: np.ndarray,
                  laf: LafSolution) -> ViewProblems:
    """The problems of ``model`` on a planar tile (V, L, 3, n) from ``fitter``'s LAF
    solution ``laf`` of it, as the model's fit poses them (``SlafWork.lm_problems``: one a
    texel over all samples, a view scale per view; ``RfWork.lm_problems``: one per view and
    texel over the lights, problem v n + t)."""
    work = SlafWork if model == "slaf" else RfWork
    y, geometry, held, start, _, *linear = work.lm_problems(fitter, planar, laf)
    group = planar.shape[1] if model == "slaf" else None
    return ViewProblems((y, geometry, held, start), linear[0] if linear else None,
                        lambda j: ReducedLobes(model, y[:, j], geometry, held[j], group))


def _cost(problem: ReducedLobes, theta: np.ndarray) -> float:
    """The float64 cost of ``problem`` at ``theta``."""
    residual = problem.residual(theta.astype(np.float64))
    return float(residual @ residual)


def _view_rows(model: ViewModel, name: str, fitter: LafSolver, planar: np.ndarray,
               laf: LafSolution, chosen: np.ndarray, cores: int, device: Device) -> list[str]:
    """Table rows of btfcl's SLAF or RF solve (under the fit's stopping rule and scipy's)
    and scipy's, on the problems of the texels ``chosen`` of a planar tile whose LAF
    solution is ``laf``."""
    nv, nl, _, n = planar.shape
    problems = view_problems(model, fitter, planar, laf)
    solver = (lobe_solver("lm_slaf", 2, nl, nv, device) if model == "slaf"
              else lobe_solver("lm_rf", 2, nl, 1, device))
    columns = chosen if model == "slaf" else (np.arange(nv)[:, None] * n + chosen).ravel()
    y, geometry, held, start = problems.arguments
    warm = columns[:16]
    solver.solve(y[:, warm], geometry, held[warm], start[warm], LONG,
                 None if problems.linear is None else problems.linear[warm])
    rows = {}
    for label, options in ((f"btfcl, the fit's rule (at most {LmOptions().max_iterations})",
                            LmOptions()), ("btfcl, scipy's rule", LONG)):
        result, seconds = timed(solver.solve, *problems.arguments, options, problems.linear)
        costs = np.array([_cost(problems.problem(j), result.theta[j]) for j in columns])
        rows[label] = (costs, seconds * cores / n)
    fits, seconds = timed(lambda: [scipy_fit(problems.problem(j), start[j]) for j in columns])
    rows["scipy"] = (np.array([cost for cost, _ in fits]), seconds / len(chosen))
    best = np.fmin.reduce([costs for costs, _ in rows.values()])
    scipy_costs, scipy_rate = rows["scipy"]
    return [f"| {name} | {model.upper()} | {label} | {1e3 * rate:.2f} | "
            f"{scipy_rate / rate:.0f} | {100 * np.mean(costs <= best * (1 + WITHIN)):.1f}% | "
            f"{costs.sum() / scipy_costs.sum():.4f} |" for label, (costs, rate) in rows.items()]


def _view_section(materials: list[str], size: int, sample: int, cores: int) -> list[str]:
    """The SLAF and RF table."""
    lines = [f"## SLAF and RF against scipy ({size}² texels, 2 lobes, luminance)", "",
             "SLAF's and RF's LM problems as their fits pose them from the tile's LAF fit "
             "(`btfcl fit`'s default LAF: 2 lobes, "
             f"{STARTS} starts), each started from the LAF solution: SLAF one problem a texel "
             "over every (view, light) sample, the lobes shared and a view scale per view "
             "solved in closed form inside the residual, the diffuse luminance held; RF one "
             "problem per view and texel over the lights, the diffuse luminance held "
             "(`benchmarks/lm_baseline.py`, `view_problems`; the 2-lobe solve from the "
             "2-lobe LAF fit, which the fit also repeats for 1 lobe from LAF's 1-lobe fit, "
             "keeping the better per texel). scipy: "
             "`least_squares(method='lm')` (MINPACK, one core) on each problem with the "
             "exact analytic Jacobian of its residual (the view scales' dependence on the "
             "lobes included), a residual that computes values only, btfcl's tolerances and "
             f"at most {LONG.max_iterations} evaluations. btfcl (OpenCL, float32, {cores} "
             "compute units) solves every problem of the tile at once, under the fit's "
             f"stopping rule (at most {LmOptions().max_iterations} iterations) and under "
             "scipy's. Time per texel and core: btfcl's wall time over the tile's "
             f"{size}² texels times its cores, scipy's over {sample} random texels (for RF "
             "each texel's 81 view problems). *Within*: the share of those problems whose "
             f"cost (float64, recomputed from each solver's lobes) is within {WITHIN:g} "
             "(relative) of the lower of the three; *cost x scipy*: their summed cost over "
             "scipy's.", "",
             "| material | model | solver | ms/texel/core | speed-up over scipy | within "
             f"{WITHIN:g} of the best here | cost x scipy |", "|---|---|---|---|---|---|---|"]
    device = get_device()
    rng = np.random.default_rng(1)
    for name in materials:
        btf = synthesize(name, size)
        fitter = LafSolver(btf.views, btf.lights, 2, STARTS, LmOptions(), device)
        planar = np.ascontiguousarray(planar_tile(btf.to_array(), 16)[..., : size * size])
        chosen = rng.choice(size * size, sample, replace=False)
        laf = fitter(planar)
        for model in ("slaf", "rf"):
            lines += _view_rows(model, name, fitter, planar, laf, chosen, cores, device)
    return [*lines, ""]


def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines of the comparisons with scipy."""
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
    return [*lines, "", *_view_section(materials, size, sample, cores)]
