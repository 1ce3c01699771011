"""Lafortune lobes (LAF, McAllister et al. 2002) and scaled Lafortune lobes (SLAF, Daubert
et al. 2001), per texel x:

    LAF(x, v, l)  = lz (rho_d + rho_s sum_k s_k(v, l)),
    SLAF(x, v, l) = T_v lz (rho_d + rho_s sum_k s_k(v, l)),
    s_k(v, l) = max(Cx vx lx + Cy vy ly + Cz vz lz, 0)^n,

with RGB albedos rho_d, rho_s and RGB view scales T_v (SLAF, per measured view, mean
luminance 1 over views). The lobes are fitted on luminance by Levenberg-Marquardt
(:mod:`btfcl.compute.lm`) with the amplitude carried by |C| (rho_s = 1 there) and the diffuse
luminance (LAF) or the view scales (SLAF) projected out; LAF keeps the best of several
starting lobes; SLAF starts from the LAF solution. The RGB albedos (and SLAF's RGB scales)
then follow by non-negative linear least squares. A SLAF texel whose eps would exceed its
LAF eps keeps the LAF solution (T = 1), so SLAF never fits worse than LAF.

Textures: ``albedo`` (2 RGB slots: rho_d, rho_s), ``lobes`` (K RGBA slots, float:
Cx, Cy, Cz, n) and for SLAF ``scale`` (V RGB slots: T_v).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from btfcl.compute.device import Device, get_device
from btfcl.compute.lm import LevenbergMarquardt, LmOptions, LmResult
from btfcl.core.btf import Btf
from btfcl.core.errors import BtfclError
from btfcl.models.base import FIT_TILE_BYTES, Timer, check_precision
from btfcl.models.lobes import (
    KINDS,
    LUMINANCE,
    LobeDecoder,
    LobeKernels,
    TextureSpec,
    TileFit,
    best_of,
    check_lobes,
    colour_candidates,
    exponent_form,
    fit_lobe_model,
    light_geometry,
    luminance,
    nonnegative_pair,
    normalisation,
    pair_geometry,
    starting_lobes,
    view_lobes,
)
from btfcl.output.model import ModelOutput

START_ITERATIONS = 8        # LM iterations of each start before the best one continues
START_SAMPLES = 1 / 3       # about this fraction of the samples ranks the starts
LOBE_TILE_BYTES = 4 * FIT_TILE_BYTES


def laf_storage(lobes: int) -> dict:
    """Paper's rule (Table 2): RGB rho_d and rho_s (1 byte each), per lobe (Cx, Cy, Cz, n)
    (2 bytes each)."""
    return {"paper_values_per_texel": 6 + 4 * lobes, "paper_bytes_per_texel": 6 + 8 * lobes}


def slaf_storage(lobes: int, views: int) -> dict:
    """LAF plus the RGB scale T_v per measured view (2 bytes each)."""
    laf = laf_storage(lobes)
    return {"paper_values_per_texel": laf["paper_values_per_texel"] + 3 * views,
            "paper_bytes_per_texel": laf["paper_bytes_per_texel"] + 6 * views}


@dataclass
class LafSolution:
    """LAF on one tile of n texels: lobes theta (n, 4K) (fitted variables), diffuse luminance
    (n,) in units of the normalisation (n,), albedos rho (n, 3, 2) (RGB x (rho_d, rho_s)),
    the LM result, and per precision kind the exported albedos and the per-view error sums
    (V, n) (eps, squares)."""

    theta: np.ndarray
    diffuse: np.ndarray
    scale: np.ndarray
    rho: dict[str, np.ndarray]
    lm: LmResult
    view_errors: dict[str, tuple[np.ndarray, np.ndarray]]

    def lobe_slots(self) -> np.ndarray:
        """(K, n, 4) lobes (Cx, Cy, Cz, n)."""
        k = self.theta.shape[1] // 4
        return exponent_form(self.theta).reshape(-1, k, 4).transpose(1, 0, 2)


class LafFitter:
    """Fits LAF to planar tiles of one BTF; the building block of all three lobe models."""

    def __init__(self, btf: Btf, lobes: int, starts: int, options: LmOptions,
                 device: Device):
        check_lobes(lobes)
        if starts < 1:
            raise BtfclError(f"starts must be at least 1, got {starts}")
        self.btf, self.lobes, self.starts, self.options = btf, lobes, starts, options
        nv, nl = len(btf.views), len(btf.lights)
        self.views = btf.views.vectors
        self.geometry = pair_geometry(btf.views, btf.lights)
        self.lights = light_geometry(btf.lights)
        self.solver = LevenbergMarquardt("laf", lobes, nv * nl, 1, device)
        self.kernels = LobeKernels(device, lobes)
        # every stride-th (view, light) pair, the stride coprime with the light count so that
        # each view contributes a different subset of lights
        stride = next(k for k in range(round(1 / START_SAMPLES), nl + 2) if math.gcd(k, nl) == 1)
        self.start_samples = np.arange(0, nv * nl, stride)
        self.start_solver = LevenbergMarquardt("laf", lobes, len(self.start_samples), 1,
                                               device)

    def luminance_fit(self, y: np.ndarray) -> LmResult:
        """The LM fit of the lobes to luminance y (S, n): the starts run START_ITERATIONS
        each on a subset of the samples, and the best of them continues on all samples."""
        zeros = np.zeros(y.shape[1], np.float32)
        if self.starts == 1:
            return self.solver.solve(y, self.geometry, zeros,
                                     starting_lobes(y, self.geometry, self.lobes, 0),
                                     self.options)
        short = LmOptions(**{**self.options.__dict__, "max_iterations": START_ITERATIONS})
        subset, geometry = y[self.start_samples], self.geometry[self.start_samples]
        best = best_of([self.start_solver.solve(subset, geometry, zeros,
                                                starting_lobes(y, self.geometry, self.lobes, j),
                                                short) for j in range(self.starts)])
        final = self.solver.solve(y, self.geometry, zeros, best.theta, self.options,
                                  linear=best.linear)
        final.iterations = final.iterations + best.iterations
        return final

    def per_view_lobes(self, theta: np.ndarray) -> np.ndarray:
        """(V, 4K, n) lobes on l in exponent form."""
        return exponent_form(view_lobes(theta, self.views)).transpose(0, 2, 1)

    def __call__(self, planar: np.ndarray) -> LafSolution:
        nv, nl, _, n = planar.shape
        y = luminance(planar).reshape(nv * nl, n)
        scale = normalisation(y, self.geometry)
        result = self.luminance_fit(y / scale)
        lobes = self.per_view_lobes(result.theta)
        moments = self.kernels.moments(planar, lobes, self.lights).sum(0)      # (9, n)
        q = moments[:3].T[:, None, :]                                           # (n, 1, 3)
        m = np.stack([moments[3:6].T, moments[6:9].T], axis=-1)                 # (n, 3, 2)
        rho = nonnegative_pair(q, m)
        candidates = colour_candidates({"rho": rho})
        rounded = {kind: candidates[kind]["rho"] for kind in KINDS}
        errors = {}
        for kind, r in rounded.items():
            diffuse = np.broadcast_to(r[..., 0].T, (nv, 3, n))
            albedo = np.broadcast_to(r[..., 1].T, (nv, 3, n))
            errors[kind] = self.kernels.errors(planar, lobes, diffuse, albedo, self.lights)
        return LafSolution(result.theta, result.linear[:, 0], scale, rounded, result, errors)


def _laf_tile(fitter: LafFitter) -> Callable[[np.ndarray, int], TileFit]:
    def tile_fit(planar: np.ndarray, texels: int) -> TileFit:
        laf = fitter(planar)
        lobes = laf.lobe_slots()
        return TileFit(
            eps={k: e.sum(0) for k, (e, _) in laf.view_errors.items()},
            squares={k: s.sum(0) for k, (_, s) in laf.view_errors.items()},
            slots={k: {"albedo": laf.rho[k].transpose(2, 0, 1), "lobes": lobes} for k in KINDS},
            lm=[laf.lm.select(slice(0, texels))], status=laf.lm.status)
    return tile_fit


class SlafFitter:
    """SLAF on planar tiles, started from LAF."""

    def __init__(self, laf: LafFitter, device: Device):
        self.laf = laf
        nv, nl = len(laf.btf.views), len(laf.btf.lights)
        self.solver = LevenbergMarquardt("slaf", laf.lobes, nl, nv, device)

    def __call__(self, planar: np.ndarray, texels: int) -> TileFit:
        laf = self.laf(planar)
        nv, nl, _, n = planar.shape
        y = luminance(planar).reshape(nv * nl, n) / laf.scale
        result = self.solver.solve(y, self.laf.geometry, laf.diffuse.astype(np.float32),
                                   laf.theta, self.laf.options, linear=np.ones((n, nv)))
        lobes = self.laf.per_view_lobes(result.theta)
        moments = self.laf.kernels.moments(planar, lobes, self.laf.lights)     # (V, 9, n)
        q = moments[:, :3].transpose(2, 0, 1)                                   # (n, V, 3)
        m = np.stack([moments[:, 3:6], moments[:, 6:9]], -1).transpose(2, 0, 1, 3)
        t = result.linear.astype(np.float64)                                    # (n, V)
        rho = nonnegative_pair((t[..., None] ** 2 * q).sum(1)[:, None, :],
                               (t[..., None, None] * m).sum(1))                # (n, 3, 2)
        d, s = rho[None, :, :, 0], rho[None, :, :, 1]                          # (1, n, 3)
        q = q.transpose(1, 0, 2)[..., None]                                     # (V, n, 3, 1)
        denominator = d**2 * q[..., 0, :] + 2 * d * s * q[..., 1, :] + s**2 * q[..., 2, :]
        numerator = d * m.transpose(1, 0, 2, 3)[..., 0] + s * m.transpose(1, 0, 2, 3)[..., 1]
        scale = np.maximum(np.divide(numerator, denominator, out=np.zeros_like(numerator),
                                     where=denominator > 0), 0)                 # (V, n, 3)
        mean = (scale @ LUMINANCE).mean(0)                                      # (n,)
        norm = np.where(mean > 0, mean, 1.0)
        scale /= norm[None, :, None]
        rho *= norm[:, None, None]
        candidates = colour_candidates({"rho": rho, "scale": scale})
        fit = TileFit({}, {}, {}, [result.select(slice(0, texels))], result.status)
        slaf_lobes = exponent_form(result.theta).reshape(n, -1, 4).transpose(1, 0, 2)
        for kind in KINDS:
            r, sc = candidates[kind]["rho"], candidates[kind]["scale"]
            diffuse = (sc * r[None, :, :, 0]).transpose(0, 2, 1)
            albedo = (sc * r[None, :, :, 1]).transpose(0, 2, 1)
            eps, squares = self.laf.kernels.errors(planar, lobes, diffuse, albedo,
                                                   self.laf.lights)
            laf_eps, laf_squares = laf.view_errors[kind]
            use_laf = laf_eps.sum(0) < eps.sum(0)
            fit.eps[kind] = np.where(use_laf, laf_eps.sum(0), eps.sum(0))
            fit.squares[kind] = np.where(use_laf, laf_squares.sum(0), squares.sum(0))
            fit.slots[kind] = {
                "albedo": np.where(use_laf[:, None, None], laf.rho[kind], r).transpose(2, 0, 1),
                "lobes": np.where(use_laf[None, :, None], laf.lobe_slots(), slaf_lobes),
                "scale": np.where(use_laf[None, :, None], 1.0, sc)}
        return fit


def _fitter(btf: Btf, lobes: int, starts: int, iterations: int,
            device: Device | None) -> LafFitter:
    return LafFitter(btf, lobes, starts, LmOptions(max_iterations=iterations),
                     device or get_device())


def _lobe_textures(lobes: int) -> dict[str, TextureSpec]:
    return {"albedo": TextureSpec(2, 3, True, "slot 0: rho_d, slot 1: rho_s (linear RGB)"),
            "lobes": TextureSpec(lobes, 4, False, "slot k: lobe k (Cx, Cy, Cz, n)")}


def fit(btf: Btf, lobes: int = 2, starts: int = 3, iterations: int = 50,
        precision: str = "auto", tile_shape: tuple[int, int] | None = None,
        device: Device | None = None, progress: bool = False,
        log: Callable[[str], None] | None = None) -> ModelOutput:
    """Fit LAF with ``lobes`` lobes, keeping per texel the best of ``starts`` starting lobe
    sets; ``iterations`` caps the LM iterations; ``precision`` applies to the albedos."""
    check_precision(precision)
    fitter = _fitter(btf, lobes, starts, iterations, device)
    timer = Timer()
    tile_shape = tile_shape or btf.default_tile_shape(LOBE_TILE_BYTES)
    parameters = {"lobes": lobes, "starts": starts, "iterations": iterations}
    return fit_lobe_model(btf, "laf", parameters, _lobe_textures(lobes), _laf_tile(fitter),
                          laf_storage(lobes), precision, tile_shape, timer, progress, log,
                          {"tile_shape": list(tile_shape)})


def fit_slaf(btf: Btf, lobes: int = 2, starts: int = 3, iterations: int = 50,
             precision: str = "auto", tile_shape: tuple[int, int] | None = None,
             device: Device | None = None, progress: bool = False,
             log: Callable[[str], None] | None = None) -> ModelOutput:
    """Fit SLAF from the LAF solution (same parameters as :func:`fit`)."""
    check_precision(precision)
    fitter = _fitter(btf, lobes, starts, iterations, device)
    slaf = SlafFitter(fitter, fitter.solver.device)
    timer = Timer()
    tile_shape = tile_shape or btf.default_tile_shape(LOBE_TILE_BYTES)
    specs = {**_lobe_textures(lobes),
             "scale": TextureSpec(len(btf.views), 3, True, "slot v: T_v (linear RGB)")}
    parameters = {"lobes": lobes, "starts": starts, "iterations": iterations}
    return fit_lobe_model(btf, "slaf", parameters, specs, slaf, slaf_storage(lobes,
                          len(btf.views)), precision, tile_shape, timer, progress, log,
                          {"tile_shape": list(tile_shape)})


class LafModel(LobeDecoder):
    """Reference decoder of a LAF output; analytic in both directions."""

    name = "laf"

    def terms(self, rows: slice, cols: slice, view: np.ndarray) -> tuple:
        lobes = np.stack([self.slot("lobes", k, rows, cols) for k in range(self.lobes)], -2)
        lobes[..., :3] *= view
        return self.slot("albedo", 0, rows, cols), self.slot("albedo", 1, rows, cols), lobes

    def view_terms(self, rows: slice, cols: slice, v: int) -> tuple:
        return self.terms(rows, cols, self.views.vectors[v])

    def render(self, view, light, rows: slice | None = None,
               cols: slice | None = None) -> np.ndarray:
        """LAF at the unit directions themselves (no blending); 0 for light.z <= 0."""
        rows = rows or slice(0, self.height)
        cols = cols or slice(0, self.width)
        light = np.asarray(light, dtype=np.float64)
        if light[2] <= 0:
            return np.zeros((rows.stop - rows.start, cols.stop - cols.start, 3))
        terms = self.terms(rows, cols, np.asarray(view, np.float64))
        return self._values(terms, light[None])[0]


class SlafModel(LafModel):
    """Reference decoder of a SLAF output, blended over the measured views."""

    name = "slaf"

    def view_terms(self, rows: slice, cols: slice, v: int) -> tuple:
        diffuse, albedo, lobes = self.terms(rows, cols, self.views.vectors[v])
        scale = self.slot("scale", v, rows, cols)
        return scale * diffuse, scale * albedo, lobes

    render = LobeDecoder.render
