"""Scaled Lafortune lobes (SLAF, Daubert et al. 2001), per texel x:

    SLAF(x, v, l) = T_v lz (rho_d + rho_s sum_k s_k(v, l)),

LAF (:mod:`btfcl.models.laf`) with an RGB view scale T_v per measured view (mean luminance 1
over views), blended over the three measured views around a query view. Started from the
LAF solution, the lobes are refitted on luminance by Levenberg-Marquardt (program
``kernels/lm_slaf.cl``) with the view scales projected out and the diffuse luminance held;
the RGB albedos and scales then follow by non-negative linear least squares. A texel whose
eps would exceed its LAF eps keeps the LAF solution (T = 1), so SLAF never fits worse than
LAF.

Textures: LAF's ``albedo`` and ``lobes``, and ``scale`` (V RGB slots: T_v).
"""

from __future__ import annotations

import numpy as np

from btfcl.compute.device import Device
from btfcl.core.colorspace import luminance as luminance_of
from btfcl.core.precision import as_stored
from btfcl.models.laf import LafSolver, laf_terms, lobe_textures, theta_slots
from btfcl.models.laf import storage as laf_storage
from btfcl.models.lobe_fit import (
    LOBE_KINDS,
    LOBE_PRECISION,
    LOBE_TEXTURE_PRECISIONS,
    LobeFitter,
    LobeWork,
    PlanarData,
    Solved,
    TextureSpec,
    TileFit,
    colour_candidates,
    lobe_solver,
    luminance,
    nonnegative_pair,
)
from btfcl.models.lobes import LobeDecoder, lobe_spec


def storage(parameters: dict, shape: tuple[int, ...]) -> dict:
    """LAF plus the RGB scale T_v per measured view (2 bytes each)."""
    laf = laf_storage(parameters, shape)
    return {"paper_values_per_texel": laf["paper_values_per_texel"] + 3 * shape[0],
            "paper_bytes_per_texel": laf["paper_bytes_per_texel"] + 6 * shape[0]}


class SlafWork(LobeWork):
    """SLAF's fit of one tile, started from LAF."""

    def build(self, device: Device) -> tuple:
        """The LAF solver and SLAF's own for 1 to K lobes (the fit nests, LafSolution.nest)."""
        laf = LafSolver.for_options(self.views, self.lights, self.options, device)
        return laf, [lobe_solver("lm_slaf", k, len(self.lights), len(self.views), device)
                     for k in range(1, self.options["lobes"] + 1)]

    def fit_planar(self, built: tuple, planar: np.ndarray, texels: int) -> TileFit:
        solver_laf, solvers = built
        return solver_laf(planar).nest(
            lambda laf: self.fit_from(solver_laf.of_lobes(laf.lobes), solvers[laf.lobes - 1],
                                     planar, texels, laf),
            groups=1)

    @staticmethod
    def colours(solver_laf: LafSolver, data: PlanarData, lobes: np.ndarray,
                view_scales: np.ndarray) -> dict[str, np.ndarray]:
        """The RGB albedos rho (n, 2, 3) (rho_d, rho_s) and view scales T (V, n, 3) of an
        uploaded planar tile (V, L, 3, n) for per-view lobes (V, 4K, n), by non-negative
        least squares from the fit's luminance view scales (n, V); T has mean luminance 1."""
        moments = solver_laf.kernels.moments(data, lobes, solver_laf.lights)       # (V, 9, n)
        q = moments[:, :3].transpose(2, 0, 1)                                   # (n, V, 3)
        m = np.stack([moments[:, 3:6], moments[:, 6:9]], -1).transpose(2, 0, 1, 3)
        t = view_scales.astype(np.float64)                                      # (n, V)
        rho = nonnegative_pair((t[..., None] ** 2 * q).sum(1)[:, None, :],
                               (t[..., None, None] * m).sum(1))                # (n, 3, 2)
        d, s = rho[None, :, :, 0], rho[None, :, :, 1]                          # (1, n, 3)
        q = q.transpose(1, 0, 2)[..., None]                                     # (V, n, 3, 1)
        denominator = d**2 * q[..., 0, :] + 2 * d * s * q[..., 1, :] + s**2 * q[..., 2, :]
        numerator = d * m.transpose(1, 0, 2, 3)[..., 0] + s * m.transpose(1, 0, 2, 3)[..., 1]
        scale = np.maximum(np.divide(numerator, denominator, out=np.zeros_like(numerator),
                                     where=denominator > 0), 0)                 # (V, n, 3)
        mean = luminance_of(scale).mean(0)                                      # (n,)
        norm = np.where(mean > 0, mean, 1.0)
        return {"rho": (rho * norm[:, None, None]).transpose(0, 2, 1),
                "scale": scale / norm[None, :, None]}

    @staticmethod
    def lm_problems(solver_laf: LafSolver, planar: np.ndarray, laf) -> tuple:
        """The arguments of SLAF's LM solve (``LevenbergMarquardt.solve``) of a planar tile
        (V, L, 3, n) from its LAF solution ``laf``: one problem a texel over every sample,
        luminance y (V L, n) in units of LAF's normalisation, the geometry, the diffuse
        luminance held, LAF's lobes as the start, and view scales of 1 as the guess."""
        nv, nl, _, n = planar.shape
        y = luminance(planar).reshape(nv * nl, n) / laf.scale
        return (y, solver_laf.geometry, laf.diffuse.astype(np.float32), laf.theta,
                solver_laf.options, np.ones((n, nv)))

    def fit_from(self, solver_laf: LafSolver, solver, planar: np.ndarray, texels: int,
                 laf) -> TileFit:
        """SLAF started from the LAF solution ``laf`` of a planar tile."""
        result = solver.solve(*self.lm_problems(solver_laf, planar, laf))
        slots = theta_slots(result.theta)
        lobes = {p: solver_laf.view_lobes(as_stored(slots, p))
                 for p in LOBE_TEXTURE_PRECISIONS}
        data = solver_laf.kernels.upload(planar)
        candidates = colour_candidates(
            {p: self.colours(solver_laf, data, lobes[p], result.linear) for p in lobes})
        fit = TileFit({}, {}, {}, {})
        for kind in LOBE_KINDS:
            r, sc = candidates[kind]["rho"].transpose(0, 2, 1), candidates[kind]["scale"]
            diffuse = (sc * r[None, :, :, 0]).transpose(0, 2, 1)
            albedo = (sc * r[None, :, :, 1]).transpose(0, 2, 1)
            eps, squares = solver_laf.kernels.errors(
                data, lobes[LOBE_PRECISION[kind]], diffuse, albedo, solver_laf.lights)
            laf_eps, laf_squares = laf.view_errors[kind]
            use_laf = laf_eps.sum(0) < eps.sum(0)
            fit.solved[kind] = Solved(
                np.where(use_laf, laf.lm.status, result.status)[:texels],
                np.where(use_laf, laf.lm.iterations, result.iterations)[:texels])
            fit.eps[kind] = np.where(use_laf, laf_eps.sum(0), eps.sum(0))
            fit.squares[kind] = np.where(use_laf, laf_squares.sum(0), squares.sum(0))
            fit.slots[kind] = {
                "albedo": np.where(use_laf[:, None, None], laf.rho[kind], r).transpose(2, 0, 1),
                "lobes": np.where(use_laf[None, :, None], laf.lobe_slots(kind),
                                  as_stored(slots, LOBE_PRECISION[kind])),
                "scale": np.where(use_laf[None, :, None], 1.0, sc)}
        return fit



class SlafFitter(LobeFitter):
    """SLAF for the fit driver."""

    work = SlafWork

    def __init__(self, run, options: dict):
        super().__init__(run, options, {
            **lobe_textures(options["lobes"]),
            "scale": TextureSpec(len(run.btf.views), 3, True, "slot v: T_v (linear RGB)")})


class SlafModel(LobeDecoder):
    """Reference decoder of a SLAF output, blended over the measured views."""

    def view_terms(self, rows: slice, cols: slice, v: int) -> tuple:
        diffuse, albedo, lobes = laf_terms(self, rows, cols, self.views.vectors[v])
        scale = self.slot("scale", v, rows, cols)
        return scale * diffuse, scale * albedo, lobes


SPEC = lobe_spec("slaf", "scaled Lafortune lobes", SlafFitter, SlafModel, storage,
                 snippets=("btf_texture.glsl", "btf_directions.glsl", "btf_laf.glsl",
                           "btf_slaf.glsl"),
                 textures=("albedo", "lobes", "scale"), directions=("views",),
                 trials=({"lobes": 2},))
