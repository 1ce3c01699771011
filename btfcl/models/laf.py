"""Lafortune lobes (LAF, McAllister et al. 2002), per texel x:

    LAF(x, v, l) = lz (rho_d + rho_s sum_k s_k(v, l)),
    s_k(v, l) = max(Cx vx lx + Cy vy ly + Cz vz lz, 0)^n,

with RGB albedos rho_d, rho_s. The lobes are fitted on luminance by Levenberg-Marquardt
(:mod:`btfcl.compute.lm`, program ``kernels/lm_laf.cl``) with the amplitude carried by |C|
(rho_s = 1 there) and the diffuse luminance projected out, keeping the best of several
starting lobes; the RGB albedos then follow by non-negative linear least squares.
:class:`LafSolver` is the building block SLAF and RF start from.

Textures: ``albedo`` (2 RGB slots: rho_d, rho_s) and ``lobes`` (K RGBA slots: Cx, Cy, Cz,
n; half floats for the rgb9e5 and half precisions, float for float).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from btfcl.compute.device import Device
from btfcl.compute.lm import NONFINITE, LmOptions, LmResult
from btfcl.core.directions import DirectionSet, unit_direction
from btfcl.core.precision import as_stored
from btfcl.models.lobe_fit import (
    LOBE_KINDS,
    LOBE_PRECISION,
    LOBE_TEXTURE_PRECISIONS,
    NULL_LOBE,
    LobeFitter,
    LobeKernels,
    LobeWork,
    PlanarData,
    Solved,
    TextureSpec,
    TileFit,
    best_of,
    colour_candidates,
    light_geometry,
    lm_options,
    lobe_peak,
    lobe_solver,
    luminance,
    nonnegative_pair,
    normalisation,
    pair_geometry,
    seed_lobe,
    starting_lobes,
)
from btfcl.models.lobes import (
    LobeDecoder,
    exponent_form,
    lobe_spec,
    per_view_lobes,
    within_measured,
)

START_ITERATIONS = 8        # LM iterations of each start before the best one continues
START_SAMPLES = 1 / 3       # about this fraction of the samples ranks the starts
NESTED_SEEDS = 4            # at most this many new lobes join the K - 1 lobes' solution


def storage(parameters: dict, shape: tuple[int, ...]) -> dict:
    """Paper's rule (Table 2): RGB rho_d and rho_s (1 byte each), per lobe (Cx, Cy, Cz, n)
    (2 bytes each)."""
    lobes = parameters["lobes"]
    return {"paper_values_per_texel": 6 + 4 * lobes, "paper_bytes_per_texel": 6 + 8 * lobes}


def lobe_textures(lobes: int) -> dict[str, TextureSpec]:
    """The textures LAF writes, and SLAF and RF start from."""
    return {"albedo": TextureSpec(2, 3, True, "slot 0: rho_d, slot 1: rho_s (linear RGB)"),
            "lobes": TextureSpec(lobes, 4, False, "slot k: lobe k (Cx, Cy, Cz, n)")}


def theta_slots(theta: np.ndarray) -> np.ndarray:
    """Lobe slots (K, n, 4) (Cx, Cy, Cz, n) of fitted variables theta (n, 4K)."""
    return exponent_form(theta).reshape(len(theta), -1, 4).transpose(1, 0, 2)


@dataclass
class LafSolution:
    """LAF on one tile of n texels: lobes theta (n, 4K) (fitted variables), diffuse luminance
    (n,) in units of the normalisation (n,), albedos rho (n, 3, 2) (RGB x (rho_d, rho_s)),
    the LM result, and per precision kind the exported albedos and the per-view error sums
    (V, n) (eps, squares); ``fewer``: the solution of K - 1 lobes it nested on (None for
    one lobe)."""

    theta: np.ndarray
    diffuse: np.ndarray
    scale: np.ndarray
    rho: dict[str, np.ndarray]
    lm: LmResult
    view_errors: dict[str, tuple[np.ndarray, np.ndarray]]
    fewer: LafSolution | None = None

    @property
    def lobes(self) -> int:
        return self.theta.shape[1] // 4

    def nest(self, fit_from: Callable[[LafSolution], TileFit], groups: int) -> TileFit:
        """``fit_from(self)`` (a model started from this LAF solution), and per texel the
        fit from the solution of fewer lobes it nested on (recursively, padded with null
        lobes after each of ``groups`` runs of lobe slots) where that one's eps is lower:
        so that SLAF and RF of K lobes never fit worse than of K - 1."""
        fit = fit_from(self)
        if self.fewer is None:
            return fit
        return fit.or_else(self.fewer.nest(fit_from, groups).padded(groups))

    def lobe_slots(self, kind: str) -> np.ndarray:
        """(K, n, 4) lobes (Cx, Cy, Cz, n) as the ``lobes`` texture of precision kind
        ``kind`` stores them."""
        return as_stored(theta_slots(self.theta), LOBE_PRECISION[kind])

    def padded(self) -> LafSolution:
        """The same fit with one more lobe, one that contributes nothing (NULL_LOBE)."""
        theta = np.concatenate([self.theta, np.tile(NULL_LOBE, (len(self.theta), 1))], axis=1)
        lm = LmResult(theta, self.lm.linear, self.lm.cost, self.lm.iterations, self.lm.status)
        return LafSolution(theta, self.diffuse, self.scale, self.rho, lm, self.view_errors)

    def or_else(self, other: LafSolution) -> LafSolution:
        """Per texel this solution, or ``other`` where other's float eps is lower."""
        better = other.view_errors["float"][0].sum(0) < self.view_errors["float"][0].sum(0)

        def pick(mine: np.ndarray, theirs: np.ndarray, axis: int = 0) -> np.ndarray:
            shape = [1] * mine.ndim
            shape[axis] = len(better)
            return np.where(better.reshape(shape), theirs, mine)

        lm = LmResult(*(pick(getattr(self.lm, name), getattr(other.lm, name))
                        for name in ("theta", "linear", "cost", "iterations", "status")))
        return LafSolution(
            pick(self.theta, other.theta), pick(self.diffuse, other.diffuse), self.scale,
            {kind: pick(rho, other.rho[kind]) for kind, rho in self.rho.items()}, lm,
            {kind: (pick(eps, other.view_errors[kind][0], 1),
                    pick(squares, other.view_errors[kind][1], 1))
             for kind, (eps, squares) in self.view_errors.items()})


class LafSolver:
    """Fits LAF to planar tiles of one BTF; the building block of all three lobe models.

    K > 1 lobes nest on K - 1: the fit of K - 1 lobes (``fewer``) runs first, its solution
    plus each seed lobe joins the starts, and a texel keeps it (with a null K-th lobe) where
    its eps is lower, so that K lobes never fit worse than K - 1.
    """

    def __init__(self, views: DirectionSet, lights: DirectionSet, lobes: int, starts: int,
                 options: LmOptions, device: Device):
        self.lobes, self.starts, self.options = lobes, starts, options
        self.fewer = (LafSolver(views, lights, lobes - 1, starts, options, device)
                      if lobes > 1 else None)
        nv, nl = len(views), len(lights)
        self.views = views.vectors
        self.geometry = pair_geometry(views, lights)
        self.lights = light_geometry(lights)
        self.solver = lobe_solver("lm_laf", lobes, nv * nl, 1, device)
        self.kernels = LobeKernels(device, lobes)
        # every stride-th (view, light) pair, the stride coprime with the light count so that
        # each view contributes a different subset of lights
        stride = next(k for k in range(round(1 / START_SAMPLES), nl + 2) if math.gcd(k, nl) == 1)
        self.start_samples = np.arange(0, nv * nl, stride)
        self.start_solver = lobe_solver("lm_laf", lobes, len(self.start_samples), 1, device)

    def luminance_fit(self, y: np.ndarray, nested: np.ndarray | None = None) -> LmResult:
        """The LM fit of the lobes to luminance y (S, n): the starts (and with ``nested``, the
        K - 1 lobes' theta (n, 4 (K - 1)), that plus each of ``starts`` seed lobes) run
        START_ITERATIONS each on a subset of the samples, and the best of them continues on
        all samples. Where that start overflows on the other samples (a steep lobe pointing
        where the subset has no sample), the fit runs again on all samples from start 0,
        whose lobes are bounded by construction."""
        zeros = np.zeros(y.shape[1], np.float32)
        peak = lobe_peak(y, self.geometry)
        starts = [starting_lobes(y, self.geometry, self.lobes, j, peak)
                  for j in range(self.starts)]
        if nested is not None:
            starts += [np.concatenate([nested, seed_lobe(peak, j, 1.0 / self.lobes)], axis=1)
                       for j in range(min(self.starts, NESTED_SEEDS))]
        if len(starts) == 1:
            return self.solver.solve(y, self.geometry, zeros, starts[0], self.options)
        short = LmOptions(**{**self.options.__dict__, "max_iterations": START_ITERATIONS})
        subset, geometry = y[self.start_samples], self.geometry[self.start_samples]
        best = best_of([self.start_solver.solve(subset, geometry, zeros, start, short)
                        for start in starts])
        final = self.solver.solve(y, self.geometry, zeros, best.theta, self.options,
                                  linear=best.linear)
        final.iterations = final.iterations + best.iterations
        overflowed = np.nonzero(final.status == NONFINITE)[0]
        if len(overflowed):
            y_over = y[:, overflowed]
            final.replace(overflowed, self.solver.solve(
                y_over, self.geometry, zeros[overflowed],
                starting_lobes(y_over, self.geometry, self.lobes, 0), self.options))
        return final

    def of_lobes(self, lobes: int) -> LafSolver:
        """This solver, or the one of ``lobes`` lobes it nests on."""
        return self if self.lobes == lobes else self.fewer.of_lobes(lobes)

    def view_lobes(self, slots: np.ndarray) -> np.ndarray:
        """(V, 4K, n) lobes on l in exponent form, of lobe slots (K, n, 4)."""
        flat = slots.transpose(1, 0, 2).reshape(slots.shape[1], -1)             # (n, 4K)
        return per_view_lobes(flat, self.views).transpose(0, 2, 1)

    def albedos(self, data: PlanarData, lobes: np.ndarray) -> np.ndarray:
        """The non-negative least-squares RGB albedos (n, 3, 2) (rho_d, rho_s) of an uploaded
        planar tile (V, L, 3, n) for per-view lobes (V, 4K, n)."""
        moments = self.kernels.moments(data, lobes, self.lights).sum(0)        # (9, n)
        q = moments[:3].T[:, None, :]                                           # (n, 1, 3)
        m = np.stack([moments[3:6].T, moments[6:9].T], axis=-1)                 # (n, 3, 2)
        return nonnegative_pair(q, m)

    def __call__(self, planar: np.ndarray) -> LafSolution:
        """LAF fitted to a planar tile (V, L, 3, n), the albedos of each precision kind
        solved for its stored lobes."""
        fewer = self.fewer(planar) if self.fewer else None
        nv, nl, _, n = planar.shape
        y = luminance(planar).reshape(nv * nl, n)
        scale = normalisation(y, self.geometry)
        result = self.luminance_fit(y / scale, fewer.theta if fewer else None)
        slots = theta_slots(result.theta)
        lobes = {p: self.view_lobes(as_stored(slots, p)) for p in LOBE_TEXTURE_PRECISIONS}
        data = self.kernels.upload(planar)
        candidates = colour_candidates(
            {p: {"rho": self.albedos(data, lobes[p]).transpose(0, 2, 1)} for p in lobes})
        rounded = {kind: candidates[kind]["rho"].transpose(0, 2, 1) for kind in LOBE_KINDS}
        errors = {}
        for kind, r in rounded.items():
            diffuse = np.broadcast_to(r[..., 0].T, (nv, 3, n))
            albedo = np.broadcast_to(r[..., 1].T, (nv, 3, n))
            errors[kind] = self.kernels.errors(data, lobes[LOBE_PRECISION[kind]], diffuse,
                                               albedo, self.lights)
        solution = LafSolution(result.theta, result.linear[:, 0], scale, rounded, result,
                               errors)
        if fewer is None:
            return solution
        merged = solution.or_else(fewer.padded())
        merged.fewer = fewer
        return merged

    @classmethod
    def for_options(cls, views: DirectionSet, lights: DirectionSet, options: dict,
                    device: Device) -> LafSolver:
        """The solver of a lobe model's checked options (lobes, starts, iterations)."""
        return cls(views, lights, options["lobes"], options["starts"], lm_options(options),
                   device)


class LafWork(LobeWork):
    """LAF's fit of one tile."""

    def build(self, device: Device) -> LafSolver:
        return LafSolver.for_options(self.views, self.lights, self.options, device)

    def fit_planar(self, built: LafSolver, planar: np.ndarray, texels: int) -> TileFit:
        laf = built(planar)
        solved = Solved(laf.lm.status[:texels], laf.lm.iterations[:texels])
        return TileFit(
            eps={k: e.sum(0) for k, (e, _) in laf.view_errors.items()},
            squares={k: s.sum(0) for k, (_, s) in laf.view_errors.items()},
            slots={k: {"albedo": laf.rho[k].transpose(2, 0, 1), "lobes": laf.lobe_slots(k)}
                   for k in LOBE_KINDS},
            solved=dict.fromkeys(LOBE_KINDS, solved))


class LafFitter(LobeFitter):
    """LAF for the fit driver."""

    work = LafWork

    def __init__(self, run, options: dict):
        super().__init__(run, options, lobe_textures(options["lobes"]))


def laf_terms(model: LobeDecoder, rows: slice, cols: slice, view: np.ndarray) -> tuple:
    """LAF's (D, A, lobes on l) at the unit ``view`` from a LAF or SLAF output's ``albedo``
    and ``lobes`` textures."""
    lobes = model.lobe_slots(0, rows, cols)                              # (h, w, K, 4)
    on_light = per_view_lobes(lobes.reshape(*lobes.shape[:2], -1), view)
    return (model.slot("albedo", 0, rows, cols), model.slot("albedo", 1, rows, cols),
            on_light.reshape(lobes.shape))


class LafModel(LobeDecoder):
    """Reference decoder of a LAF output; analytic in both directions."""

    def view_terms(self, rows: slice, cols: slice, v: int) -> tuple:
        return laf_terms(self, rows, cols, self.views.vectors[v])

    def render(self, view, light, rows: slice | None = None,
               cols: slice | None = None) -> np.ndarray:
        """LAF at the directions (3,) themselves, made unit (no blending; its lobes within
        the measured elevation); 0 for light.z <= 0."""
        rows = rows or slice(0, self.height)
        cols = cols or slice(0, self.width)
        view, light = unit_direction(view, "view"), unit_direction(light, "light")
        if light[2] <= 0:
            return np.zeros((rows.stop - rows.start, cols.stop - cols.start, 3))
        view = within_measured(view[None], self.measured_theta)[0]
        terms = laf_terms(self, rows, cols, view)
        return self._values(terms, light[None],
                            within_measured(light[None], self.measured_theta))[0]


# A LAF tap is four texel reads and two lobes, so its level filters take 3 taps on every
# footprint: in a loop of varying length, which a SIMD renderer runs to its longest lane,
# and with a fourth tap, the mipmap filter took 2.3x nearest texels' frame time on llvmpipe
# (docs/benchmarks.md, "Filtering a tiled plane at a grazing angle")
SPEC = lobe_spec("laf", "Lafortune lobes", LafFitter, LafModel, storage,
                 snippets=("btf_texture.glsl", "btf_laf.glsl"), textures=("albedo", "lobes"),
                 directions=(), trials=({"lobes": 1}, {"lobes": 2}), taps=3,
                 constant_taps=True)
