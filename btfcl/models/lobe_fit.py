"""What the lobe models' fitters (LAF, SLAF, RF) share: luminance and sample geometry,
starting lobes, the RGB albedos' closed-form solutions, the OpenCL moments and error kernels
(``kernels/lobes.cl``), and :class:`LobeFitter`, which keeps the textures and solver
statistics of a lobe fit for the driver."""

from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from btfcl.compute.device import Device
from btfcl.compute.lm import (
    STATUS_NAMES,
    LevenbergMarquardt,
    LmOptions,
    LmResult,
    lm_histograms,
    worst_status,
)
from btfcl.core.btf import Tile
from btfcl.core.colorspace import LUMINANCE_WEIGHTS
from btfcl.core.directions import DirectionSet
from btfcl.core.errors import BtfclError
from btfcl.core.precision import HALF_MAX, HALF_RANGED, as_stored, stored
from btfcl.models.fitter import (
    FitRun,
    ModelFitter,
    TilePart,
    TileWork,
    planar_tile,
)
from btfcl.models.lobes import EXPONENT_MAX, exponent_form, lobe_defines
from btfcl.output.model import TextureSet
from btfcl.output.textures import SlotLayout

# starting lobes (direction of C, exponent): specular, retro-reflective, broad forward
# scattering, near-diffuse; start j gives lobe k the seed (j + k) mod 4
SEEDS = (((-1.0, -1.0, 1.0), 30.0), ((1.0, 1.0, 1.0), 8.0), ((-1.0, -1.0, 1.0), 4.0),
         ((0.0, 0.0, 1.0), 1.5))
PLANAR_WIDTH = 16      # texels of a planar tile are padded to a multiple of this, which
                       # every launch profile's lm_width and lane_width divide
# the precisions a lobe fit measures, fewest bytes first, and per precision that of the
# ``lobes`` texture (the colour textures take the precision itself; docs/models.md)
LOBE_KINDS = ("rgb9e5", "half", "float")
LOBE_PRECISION = {"rgb9e5": "half", "half": "half", "float": "float"}
LOBE_TEXTURE_PRECISIONS = tuple(dict.fromkeys(LOBE_PRECISION.values()))   # half, float


def lobe_solver(program: str, lobes: int, group: int, groups: int,
                device: Device) -> LevenbergMarquardt:
    """The LM solver of a lobe model's program (``lm_laf``, ``lm_slaf``, ``lm_rf``)."""
    return LevenbergMarquardt(program, lobe_defines(lobes), group, groups, device)


def luminance(planar: np.ndarray) -> np.ndarray:
    """Y of a planar tile (V, L, 3, n), RGB on axis 2 (``btfcl.core.colorspace.luminance``
    takes RGB last): shape (V, L, n), float32."""
    return np.einsum("vlcn,c->vln", planar, LUMINANCE_WEIGHTS.astype(np.float32))


def pair_geometry(views: DirectionSet, lights: DirectionSet) -> np.ndarray:
    """(vx lx, vy ly, vz lz, lz) for every (view, light) pair, views outer: (V L, 4)."""
    v, li = views.vectors, lights.vectors
    w = (v[:, None, :] * li[None, :, :]).reshape(-1, 3)
    lz = np.broadcast_to(li[None, :, 2], (len(v), len(li))).reshape(-1, 1)
    return np.concatenate([w, lz], axis=1).astype(np.float32)


def light_geometry(lights: DirectionSet) -> np.ndarray:
    """(lx, ly, lz, lz) for every light: (L, 4)."""
    li = lights.vectors
    return np.concatenate([li, li[:, 2:]], axis=1).astype(np.float32)


def normalisation(y: np.ndarray, geometry: np.ndarray) -> np.ndarray:
    """Per problem the largest Y / lz of luminance y (S, n) (1 where it is not positive): the
    lobes are fitted to y divided by it, and the albedos, solved afterwards on the data
    itself, carry the amplitude."""
    largest = (y / geometry[:, 3:4]).max(0)
    return np.where(largest > 0, largest, 1.0).astype(np.float32)


def spread_seed(index: int) -> tuple[tuple[float, float, float], float]:
    """The ``index``-th lobe (direction, exponent) of a sequence that covers the lobes
    evenly: unit directions on a golden-angle spiral over the upper hemisphere (z from 0.2),
    exponents from 1 to 300, log-uniform, by another golden-ratio sequence. The same for
    every texel, so that a fit does not depend on its tiles."""
    z = 0.2 + 0.8 * ((index * 0.6180339887) % 1.0)
    phi = index * 2.399963229728653
    r = np.sqrt(1.0 - z * z)
    return (r * np.cos(phi), r * np.sin(phi), z), float(np.exp(((index * 0.7548776662) % 1.0)
                                                                * np.log(300.0)))


def lobe_peak(y: np.ndarray, geometry: np.ndarray) -> np.ndarray:
    """Per problem (n,) the range of Y / lz above its median for luminance y (S, n), what the
    starting lobes' amplitudes follow."""
    ratio = y / geometry[:, 3:4]
    # the median from a copy with each problem's samples contiguous, along which NumPy's
    # partition runs far faster (a 32² LAF tile's two calls: 0.09 s against 0.32 s here)
    peak = ratio.max(0) - np.median(np.ascontiguousarray(ratio.T), axis=1)
    return np.maximum(peak, 1e-6 * np.maximum(np.abs(ratio).max(0), 1e-12))


def seed_lobe(peak: np.ndarray, seed: int, share: float) -> np.ndarray:
    """Lobe ``seed`` (SEEDS[seed] for the first four, :func:`spread_seed` beyond), theta
    (n, 4), with amplitude ``share`` times the ``peak`` (n,) (:func:`lobe_peak`) at its
    peak."""
    direction, n = SEEDS[seed] if seed < len(SEEDS) else spread_seed(seed - len(SEEDS))
    size = (peak * share) ** (1.0 / n)
    lobe = np.empty((len(peak), 4))
    lobe[:, :3] = size[:, None] * np.array(direction)
    lobe[:, 3] = np.log(n / (EXPONENT_MAX - n))
    return lobe


def starting_lobes(y: np.ndarray, geometry: np.ndarray, lobes: int, start: int,
                   peak: np.ndarray | None = None) -> np.ndarray:
    """Start ``start`` for luminance data y (S, n): theta (n, 4 K), each lobe with amplitude
    peak / K (:func:`seed_lobe`; ``peak``: :func:`lobe_peak`, computed where not given).
    Starts 0-3 rotate the four SEEDS (lobe k from seed (start + k) mod 4); later ones take
    the lobes of :func:`spread_seed` in turn."""
    peak = lobe_peak(y, geometry) if peak is None else peak
    if start < len(SEEDS):
        seeds = [(start + k) % len(SEEDS) for k in range(lobes)]
    else:
        seeds = [len(SEEDS) + (start - len(SEEDS)) * lobes + k for k in range(lobes)]
    return np.concatenate([seed_lobe(peak, seed, 1.0 / lobes) for seed in seeds], axis=1)


def best_of(results: list[LmResult]) -> LmResult:
    """Per problem the result with the lowest cost."""
    costs = np.stack([np.where(np.isfinite(r.cost), r.cost, np.inf) for r in results])
    best = costs.argmin(0)
    pick = np.arange(len(best))

    def choose(name: str) -> np.ndarray:
        return np.stack([getattr(r, name) for r in results])[best, pick]

    return LmResult(choose("theta"), choose("linear"), choose("cost"), choose("iterations"),
                    choose("status"))


def nonnegative_pair(q: np.ndarray, m: np.ndarray) -> np.ndarray:
    """argmin over x >= 0 of x^T Q x - 2 m^T x for 2 x 2 systems, Q given as q (..., 3) =
    (Q00, Q01, Q11) and m (..., 2): shape (..., 2). The unconstrained solution if it is
    feasible, else the better of the two one-variable solutions (0 where Q is 0)."""
    q00, q01, q11 = np.moveaxis(q, -1, 0)
    m0, m1 = np.moveaxis(m, -1, 0)

    def ratio(a, b):
        return np.divide(a, b, out=np.zeros(np.broadcast(a, b).shape), where=b > 0)

    det = q00 * q11 - q01 * q01
    full = np.stack([ratio(q11 * m0 - q01 * m1, det), ratio(q00 * m1 - q01 * m0, det)], -1)
    only_d = np.stack([np.maximum(ratio(m0, q00), 0), np.zeros_like(m0)], -1)
    only_s = np.stack([np.zeros_like(m1), np.maximum(ratio(m1, q11), 0)], -1)

    def objective(x):
        return (q00 * x[..., 0] ** 2 + 2 * q01 * x[..., 0] * x[..., 1] + q11 * x[..., 1] ** 2
                - 2 * (m0 * x[..., 0] + m1 * x[..., 1]))

    one = np.where((objective(only_d) <= objective(only_s))[..., None], only_d, only_s)
    feasible = (full >= 0).all(-1) & (det > 1e-12 * np.maximum(q00 * q11, 1e-300))
    return np.where(feasible[..., None], full, one)


def colour_candidates(values: dict[str, dict[str, np.ndarray]]
                      ) -> dict[str, dict[str, np.ndarray]]:
    """The colour parameters (RGB on axis -1) as a decoder reads them back from each
    precision kind, {kind: {name: array}}, from ``values`` per lobe texture precision
    (LOBE_TEXTURE_PRECISIONS: the colours solved for the lobes as that texture stores
    them); half and rgb9e5 saturate near the half-float range, so their error stays finite
    (a fit whose values exceed it is exported as float)."""
    return {kind: {k: as_stored(v, kind) for k, v in values[LOBE_PRECISION[kind]].items()}
            for kind in LOBE_KINDS}


def peak_normalised(lobes: np.ndarray, lights: np.ndarray, where: np.ndarray) -> np.ndarray:
    """Per-view lobes (V, 4K, n) in exponent form rescaled at the (view, texel) pairs
    ``where`` (V, n) says, if their largest lobe peaks below 1 over the lights (L, 3): with
    t = 1 / that peak, each lobe's (a, b, c) times t^(1 / n_k) multiplies the lobe by t, so
    the least-squares albedo solved afterwards is divided by t and the model is unchanged
    (a near-zero lobe fitted with a huge albedo becomes a peak of 1 and an albedo half
    floats hold). A lobe zero at every light keeps its (a, b, c), so it shrinks by 1 / t
    between the lights; pairs where a rescaled (a, b, c) would exceed the half-float range
    stay as they are."""
    views, count = len(lobes), lobes.shape[1] // 4
    shaped = lobes.reshape(views, count, 4, -1)
    # each lobe's largest base over the lights, view by view (a (K, L, n) array at a time)
    bases = np.stack([np.einsum("lj,kjn->kln", lights, shaped[v, :, :3]).max(1)
                      for v in range(views)])                               # (V, K, n)
    # (an exponent of 0, from u below about -745, divides by 0: the comparisons with the
    # NaN or infinity it gives are false, and the pair stays as it is)
    with np.errstate(divide="ignore", invalid="ignore"):
        log_peaks = np.where(bases > 0, shaped[:, :, 3] * np.log(np.maximum(bases, 0)),
                             -np.inf)                                        # (V, K, n)
        log_c = np.log(np.abs(shaped[:, :, :3]).max(2))                      # (V, K, n)
        largest = log_peaks.max(1)                                           # (V, n)
        log_t = np.where(where & np.isfinite(largest) & (largest < 0), -largest, 0.0)
        log_factors = np.where(bases > 0, log_t[:, None] / shaped[:, :, 3], 0.0)
        fits = ((log_c + log_factors <= np.log(HALF_MAX)) & (log_factors <= 700)).all(1)
    scaled = shaped.copy()
    scaled[:, :, :3] *= np.exp(np.where(fits[:, None], log_factors, 0.0))[:, :, None]
    return scaled.reshape(lobes.shape)


@dataclass(frozen=True)
class PlanarData:
    """A planar tile (V, L, 3, n) and its copy on the device, uploaded once for every
    moments and error pass over it (:meth:`LobeKernels.upload`)."""

    array: np.ndarray
    buffer: cl.Buffer


class LobeKernels:
    """``lobe_moments`` and ``lobe_error`` (kernels/lobes.cl) for one lobe count."""

    def __init__(self, device: Device, lobes: int):
        self.device, self.lobes = device, lobes
        self.vw = device.profile.lane_width
        program = device.program("lobes", {"VW": self.vw, **lobe_defines(lobes)})
        self._moments = cl.Kernel(program, "lobe_moments")
        self._error = cl.Kernel(program, "lobe_error")

    def _input(self, array: np.ndarray) -> cl.Buffer:
        mf = cl.mem_flags
        return cl.Buffer(self.device.context, mf.READ_ONLY | mf.COPY_HOST_PTR,
                         hostbuf=np.ascontiguousarray(array, dtype=np.float32))

    def upload(self, planar: np.ndarray) -> PlanarData:
        """A planar tile (V, L, 3, n) on the device, for :meth:`moments` and :meth:`errors`."""
        return PlanarData(planar, self._input(planar))

    def _run(self, kernel, data: PlanarData, lobes: np.ndarray, lights: np.ndarray,
             extra: list, planes: int) -> np.ndarray:
        device = self.device
        nv, nl, _, n = data.array.shape
        out = np.empty((planes, nv, n) if kernel is self._error else (nv, planes, n), np.float32)
        buffer = cl.Buffer(device.context, cl.mem_flags.WRITE_ONLY, size=out.nbytes)
        device.launch(kernel, (n // self.vw, nv), data.buffer, self._input(lobes),
               *extra, self._input(lights), np.int32(nl), np.int32(n), buffer)
        cl.enqueue_copy(device.queue, out, buffer)
        return out.astype(np.float64)

    def moments(self, data: PlanarData, lobes: np.ndarray, lights: np.ndarray) -> np.ndarray:
        """Per view the light sums (V, 9, n) for an uploaded planar tile (V, L, 3, n) and
        per-view lobes (V, 4K, n) in exponent form; lights (L, 4) from
        :func:`light_geometry`."""
        return self._run(self._moments, data, lobes, lights, [], 9)

    def errors(self, data: PlanarData, lobes: np.ndarray, diffuse: np.ndarray,
               albedo: np.ndarray, lights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per view and texel the sums over lights of the RGB error norm and its square,
        (V, n) each, for the model lz (D + A S) with D, A (V, 3, n)."""
        out = self._run(self._error, data, lobes, lights,
                        [self._input(diffuse), self._input(albedo)], 2)
        return out[0], out[1]


NULL_LOBE = (0.0, 0.0, -1.0, 0.0)   # theta of a lobe facing away from every sample: none


@dataclass
class Solved:
    """The solver's state of each exported solution: status and trial steps per problem,
    (texels,) or (V, texels) for RF's problems per view and texel."""

    status: np.ndarray
    iterations: np.ndarray

    @property
    def per_texel(self) -> np.ndarray:
        """The state of each texel (texels,): the worst over its problems."""
        return worst_status(self.status.reshape(-1, self.status.shape[-1]), axis=0)


@dataclass
class TileFit:
    """One planar tile's fit: per precision kind the per-texel eps sums over (v, l) pairs
    (n,), squared-error sums (n,) and texture slots {texture: (slots, n, channels)}; per kind
    the solver's state of the solutions it exports (LAF's where a texel keeps LAF's) for the
    tile's ``texels`` texels, per problem (RF: per view and texel)."""

    eps: dict[str, np.ndarray]
    squares: dict[str, np.ndarray]
    slots: dict[str, dict[str, np.ndarray]]
    solved: dict[str, Solved]

    def padded(self, groups: int) -> TileFit:
        """The same fit with a null lobe (NULL_LOBE, exponent form) after each of the
        ``groups`` runs of lobe slots (RF: one per view; else one)."""
        null = exponent_form(np.array([NULL_LOBE]))[0]
        slots = {}
        for kind, textures in self.slots.items():
            lobes = textures["lobes"]
            runs = lobes.reshape(groups, -1, *lobes.shape[1:])
            extra = np.broadcast_to(null, (groups, 1, *lobes.shape[1:]))
            slots[kind] = {**textures,
                           "lobes": np.concatenate([runs, extra], 1).reshape(-1, *lobes.shape[1:])}
        return TileFit(self.eps, self.squares, slots, self.solved)

    def or_else(self, other: TileFit) -> TileFit:
        """Per precision kind and texel this fit, or ``other`` (of as many slots) where
        other's eps is lower."""
        fit = TileFit({}, {}, {}, {})
        for kind in self.eps:
            better = other.eps[kind] < self.eps[kind]                          # (n,)
            chosen = better[: self.solved[kind].status.shape[-1]]              # (texels,)
            fit.eps[kind] = np.where(better, other.eps[kind], self.eps[kind])
            fit.squares[kind] = np.where(better, other.squares[kind], self.squares[kind])
            fit.slots[kind] = {name: np.where(better[None, :, None], other.slots[kind][name],
                                              values)
                               for name, values in self.slots[kind].items()}
            mine, theirs = self.solved[kind], other.solved[kind]
            fit.solved[kind] = Solved(np.where(chosen, theirs.status, mine.status),
                                      np.where(chosen, theirs.iterations, mine.iterations))
        return fit


@dataclass(frozen=True)
class TextureSpec:
    """A lobe model texture: slots, channels, whether it takes the chosen precision
    (colour) or LOBE_PRECISION's for it (lobe parameters), and what it holds."""

    count: int
    channels: int
    colour: bool
    content: str


def merge_histograms(total: dict, counts: dict) -> None:
    """Add status and iteration histograms ({key: {value: count}}) to ``total``."""
    for key, bucket in counts.items():
        into = total.setdefault(key, {})
        for value, count in bucket.items():
            into[value] = into.get(value, 0) + count


@dataclass
class LobeValues:
    """A tile's values of a lobe model, per precision kind: its texture slots {texture:
    (slots, h w, channels)}, the LM status map (h, w) and the LM histograms of the exported
    solutions."""

    slots: dict[str, dict[str, np.ndarray]]
    status: dict[str, np.ndarray]
    histograms: dict[str, dict]


class LobeWork(TileWork):
    """A lobe model's fit of one tile over the direction sets ``views`` and ``lights``: a
    subclass builds its solvers for a device (:meth:`build`) and fits planar tiles with them
    (:meth:`fit_planar`)."""

    # between its kernels a tile's host work (starts, colour solves) leaves the device idle:
    # a second tile's kernels fill it
    in_flight = 2

    def __init__(self, views: DirectionSet, lights: DirectionSet, options: dict):
        self.views, self.lights, self.options = views, lights, options

    @abstractmethod
    def fit_planar(self, built, planar: np.ndarray, texels: int) -> TileFit:
        """Fit a planar tile (V, L, 3, n) whose first ``texels`` columns are texels, with
        what :meth:`build` made."""

    def __call__(self, tile: Tile, device: Device, timer) -> TilePart:
        h, w = tile.data.shape[2:4]
        n = h * w
        with timer.phase("fit"):
            planar = planar_tile(tile.data, PLANAR_WIDTH, self.scratch)
            fit = self.fit_planar(self.built(device), planar, n)
        histograms = {kind: lm_histograms(fit.solved[kind].status.ravel(),
                                          fit.solved[kind].iterations.ravel())
                      for kind in LOBE_KINDS}
        slots = {kind: {name: values[:, :n] for name, values in fit.slots[kind].items()}
                 for kind in LOBE_KINDS}
        errors = {kind: (fit.eps[kind][:n].reshape(h, w), float(fit.squares[kind][:n].sum()))
                  for kind in LOBE_KINDS}
        status = {kind: fit.solved[kind].per_texel.reshape(h, w) for kind in LOBE_KINDS}
        return TilePart(errors, LobeValues(slots, status, histograms))


class LobeFitter(ModelFitter):
    """The driver's side of a lobe model, whose tiles its ``work`` (a :class:`LobeWork`)
    fits: its textures as each precision kind (LOBE_KINDS) would store them (the kinds'
    fits may keep different solutions per texel), and of the solutions each kind exports
    the LM histograms and the per-texel status map (``lm_status``)."""

    precision_of = "colours"
    kinds = LOBE_KINDS
    half_ranged = HALF_RANGED
    work: type[LobeWork]

    def __init__(self, run: FitRun, options: dict, specs: dict[str, TextureSpec]):
        super().__init__(run, options)
        _, _, height, width, _ = run.btf.shape
        self.specs = specs
        self.layouts = {k: SlotLayout.plan(s.count, height, width, s.channels)
                        for k, s in specs.items()}
        for texture, layout in self.layouts.items():
            if layout.arrays > 1:
                raise BtfclError(f"{run.model}: the {texture} texture needs {layout.arrays} "
                                 "texture arrays; the lobe runtime reads one; fit a lower "
                                 "resolution")
        self.arrays = {kind: {k: layout.allocate("float") for k, layout in self.layouts.items()}
                       for kind in LOBE_KINDS}
        self.status = {kind: np.zeros((height, width), np.uint8) for kind in LOBE_KINDS}
        self.histograms: dict[str, dict] = {kind: {} for kind in LOBE_KINDS}
        self._largest = 0.0

    def tile_work(self) -> LobeWork:
        return self.work(self.run.btf.views, self.run.btf.lights, self.options)

    def keep(self, rows: slice, cols: slice, values: LobeValues) -> None:
        h, w = values.status["float"].shape
        for kind in LOBE_KINDS:
            merge_histograms(self.histograms[kind], values.histograms[kind])
            self.status[kind][rows, cols] = values.status[kind]
            for texture, slots in values.slots[kind].items():
                for slot in range(slots.shape[0]):
                    self.layouts[texture].put(self.arrays[kind][texture], slot, rows, cols,
                                              slots[slot].reshape(h, w, -1))
        self._largest = max([self._largest] + [
            float(np.abs(values.slots["float"][k]).max(initial=0)) for k in self.specs])

    def largest(self) -> float:
        return self._largest

    def textures(self, precision: str) -> dict[str, TextureSet]:
        textures = {}
        for texture, spec in self.specs.items():
            kind = precision if spec.colour else LOBE_PRECISION[precision]
            textures[texture] = TextureSet(
                self.layouts[texture], kind,
                [stored(a, kind) for a in self.arrays[precision][texture]], spec.content)
        return textures

    def summary(self, precision: str) -> dict:
        """The LM histograms of the solutions ``precision`` exports, statuses in STATUS_NAMES
        order and iteration counts ascending (whatever order the tiles came in)."""
        histograms = self.histograms[precision]
        status = histograms.get("status", {})
        return {"lm": {"status": {name: status[name] for name in STATUS_NAMES if name in status},
                       "iterations": dict(sorted(histograms.get("iterations", {}).items()))}}

    def maps(self, precision: str) -> dict[str, np.ndarray]:
        return {"lm_status": self.status[precision]}

    def note(self, precision: str) -> str:
        status = ", ".join(f"{k} {v}" for k, v in self.summary(precision)["lm"]["status"].items())
        return f"; LM problems: {status}"


def lm_options(options: dict) -> LmOptions:
    """The solver's stopping rules for a lobe model's options."""
    return LmOptions(max_iterations=options["iterations"])
