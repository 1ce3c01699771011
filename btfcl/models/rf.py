"""Reflectance fields (RF, Meseth et al. 2003): per texel x and measured view v,

    RF_v(x, l) = lz (rho_d + rho_v sum_k max(a_k lx + b_k ly + c_k lz, 0)^n_k),

blended over the three measured views around a query view. rho_d (RGB) is LAF's diffuse
albedo, fitted per texel first and held; each view's lobes are then fitted on luminance by
Levenberg-Marquardt from the LAF lobes (a, b, c) = (Cx vx, Cy vy, Cz vz), and its RGB albedo
rho_v by non-negative least squares for the lobes as stored. Where rho_v would come near
the largest RGB9E5 value (lobes near zero at every light), the lobes are first rescaled to
peak at 1 (``peak_normalised``: the same model, with an albedo half floats hold). A (texel,
view) whose error sum would exceed LAF's keeps LAF's lobes and rho_s there, so RF never fits
worse than LAF.

Textures: ``albedo`` (V + 1 RGB slots: rho_d, then rho_v) and ``lobes`` (V K RGBA slots:
slot v K + k holds (a, b, c, n) of lobe k in view v; half floats for the rgb9e5 and half
precisions, float for float).
"""

from __future__ import annotations

import numpy as np

from btfcl.compute.device import Device
from btfcl.core.colorspace import luminance as luminance_of
from btfcl.core.precision import RGB9E5_MAX, as_stored
from btfcl.models import lobe_fit
from btfcl.models.laf import LafSolver, theta_slots
from btfcl.models.lobe_fit import LobeFitter, LobeWork, Solved, TextureSpec, TileFit
from btfcl.models.lobes import LobeDecoder, exponent_form, lobe_spec, per_view_lobes


def storage(parameters: dict, shape: tuple[int, ...]) -> dict:
    """Paper's rule (Table 2): RGB rho_d (1 byte each), per view RGB rho_v and per lobe
    (a, b, c, n) (2 bytes each)."""
    lobes, views = parameters["lobes"], shape[0]
    return {"paper_values_per_texel": 3 + views * (3 + 4 * lobes),
            "paper_bytes_per_texel": 3 + views * (6 + 8 * lobes)}


class RfWork(LobeWork):
    """RF's fit of one tile, started from LAF."""

    def build(self, device: Device) -> tuple:
        """The LAF solver and RF's own for 1 to K lobes (one problem per texel and view, over
        the lights; the fit nests, LafSolution.nest)."""
        laf = LafSolver.for_options(self.views, self.lights, self.options, device)
        return laf, [lobe_fit.lobe_solver("lm_rf", k, len(self.lights), 1, device)
                     for k in range(1, self.options["lobes"] + 1)]

    def fit_planar(self, built: tuple, planar: np.ndarray, texels: int) -> TileFit:
        solver_laf, solvers = built
        return solver_laf(planar).nest(
            lambda laf: self.fit_from(solver_laf.of_lobes(laf.lobes), solvers[laf.lobes - 1],
                                     planar, texels, laf),
            groups=len(self.views))

    @staticmethod
    def albedos(solver_laf: LafSolver, data: lobe_fit.PlanarData, lobes: np.ndarray,
                rho_d: np.ndarray) -> np.ndarray:
        """The non-negative least-squares RGB albedos rho_v (V, 3, n) of an uploaded planar
        tile (V, L, 3, n) for per-view lobes (V, 4K, n), rho_d (n, 3) held."""
        moments = solver_laf.kernels.moments(data, lobes, solver_laf.lights)       # (V, 9, n)
        q1, q2 = moments[:, 1, None], moments[:, 2, None]                       # (V, 1, n)
        excess = moments[:, 6:9] - rho_d.T[None] * q1
        return np.maximum(np.divide(excess, q2, out=np.zeros_like(excess), where=q2 > 0), 0)

    @staticmethod
    def lm_problems(solver_laf: LafSolver, planar: np.ndarray, laf) -> tuple:
        """The arguments of RF's LM solve (``LevenbergMarquardt.solve``) of a planar tile
        (V, L, 3, n) from its LAF solution ``laf``: one problem per view and texel (problem
        v n + t) over the lights, luminance y (L, V n) in units of LAF's normalisation, the
        lights' geometry, the diffuse luminance held, and LAF's lobes in each view as the
        start."""
        nv, nl, _, n = planar.shape
        y = lobe_fit.luminance(planar) / laf.scale
        y = y.transpose(1, 0, 2).reshape(nl, nv * n)                            # (L, V n)
        start = per_view_lobes(laf.theta, solver_laf.views).reshape(nv * n, 4 * laf.lobes)
        rho_d = laf.rho["float"][..., 0]                                        # (n, 3)
        held = np.tile((luminance_of(rho_d) / laf.scale).astype(np.float32), nv)
        return y, solver_laf.lights, held, start, solver_laf.options

    def fit_from(self, solver_laf: LafSolver, solver, planar: np.ndarray, texels: int,
                 laf) -> TileFit:
        """RF started from the LAF solution ``laf`` of a planar tile."""
        nv, _, _, n = planar.shape
        k = laf.lobes
        rho_d = laf.rho["float"][..., 0]                                        # (n, 3)
        result = solver.solve(*self.lm_problems(solver_laf, planar, laf))
        lobes = exponent_form(result.theta.reshape(nv, n, 4 * k)).transpose(0, 2, 1)
        data = solver_laf.kernels.upload(planar)

        def solved(lobes: np.ndarray) -> tuple[dict, dict]:
            stored = {p: as_stored(lobes, p) for p in lobe_fit.LOBE_TEXTURE_PRECISIONS}
            return stored, {p: self.albedos(solver_laf, data, s, rho_d)
                            for p, s in stored.items()}

        stored, albedos = solved(lobes)
        # views whose albedo, for the lobes as either precision stores them, comes near the
        # largest RGB9E5 value (half floats' is slightly larger)
        huge = np.any([a.max(1) > RGB9E5_MAX / 2 for a in albedos.values()], axis=0)
        if huge.any():
            stored, albedos = solved(
                lobe_fit.peak_normalised(lobes, solver_laf.lights[:, :3], huge))
        lobes = stored
        candidates = lobe_fit.colour_candidates(
            {p: {"rho_d": rho_d, "rho_v": albedos[p].transpose(0, 2, 1)} for p in lobes})
        # LAF's lobes in per-view form, as each lobe texture precision stores them
        laf_view_lobes = solver_laf.view_lobes(theta_slots(laf.theta))
        laf_stored = {p: as_stored(laf_view_lobes, p) for p in lobes}
        errors = solver_laf.kernels.errors
        fit = TileFit({}, {}, {}, {})
        for kind in lobe_fit.LOBE_KINDS:
            d, a = candidates[kind]["rho_d"], candidates[kind]["rho_v"].transpose(0, 2, 1)
            diffuse = np.broadcast_to(d.T, (nv, 3, n))
            rf_lobes = lobes[lobe_fit.LOBE_PRECISION[kind]]
            eps, squares = errors(data, rf_lobes, diffuse, a, solver_laf.lights)
            laf_lobes = laf_stored[lobe_fit.LOBE_PRECISION[kind]]
            laf_albedo = np.broadcast_to(laf.rho[kind][..., 1].T, (nv, 3, n))
            laf_eps, laf_squares = errors(data, laf_lobes, diffuse, laf_albedo,
                                          solver_laf.lights)
            use_laf = laf_eps < eps                                             # (V, n)
            status = np.where(use_laf, laf.lm.status, result.status.reshape(nv, n))
            steps = np.where(use_laf, laf.lm.iterations, result.iterations.reshape(nv, n))
            fit.solved[kind] = Solved(status[:, :texels], steps[:, :texels])
            albedo = np.where(use_laf[:, None], laf_albedo, a)                  # (V, 3, n)
            chosen = np.where(use_laf[:, None], laf_lobes, rf_lobes)            # (V, 4K, n)
            fit.eps[kind] = np.where(use_laf, laf_eps, eps).sum(0)
            fit.squares[kind] = np.where(use_laf, laf_squares, squares).sum(0)
            fit.slots[kind] = {
                "albedo": np.concatenate([d[None], albedo.transpose(0, 2, 1)]),
                "lobes": chosen.reshape(nv, k, 4, n).transpose(0, 1, 3, 2).reshape(
                    nv * k, n, 4)}
        return fit



class RfFitter(LobeFitter):
    """RF for the fit driver."""

    work = RfWork

    def __init__(self, run, options: dict):
        nv = len(run.btf.views)
        super().__init__(run, options, {
            "albedo": TextureSpec(nv + 1, 3, True,
                                  "slot 0: rho_d; slot 1 + v: rho_v (linear RGB)"),
            "lobes": TextureSpec(nv * options["lobes"], 4, False,
                                 "slot v*K + k: lobe k of view v (a, b, c, n)")})


class RfModel(LobeDecoder):
    """Reference decoder of an RF output, blended over the measured views."""

    def view_terms(self, rows: slice, cols: slice, v: int) -> tuple:
        return (self.slot("albedo", 0, rows, cols), self.slot("albedo", 1 + v, rows, cols),
                self.lobe_slots(v * self.lobes, rows, cols))


SPEC = lobe_spec("rf", "reflectance fields", RfFitter, RfModel, storage,
                 snippets=("btf_texture.glsl", "btf_directions.glsl", "btf_laf.glsl",
                           "btf_rf.glsl"),
                 textures=("albedo", "lobes"), directions=("views",), trials=({"lobes": 2},))
