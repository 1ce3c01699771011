"""What the lobe models (LAF, SLAF, RF) share: luminance and sample geometry, starting
lobes, the RGB albedos' closed-form solutions, the OpenCL moments and error kernels
(``kernels/lobes.cl``) and the reference decoder.

Every lobe model is evaluated in a per-view form: for measured view v the value at light l
is lz (D_v + A_v S_v(l)) with S_v(l) = sum_k max(a_k lx + b_k ly + c_k lz, 0)^n_k. LAF has
D_v = rho_d, A_v = rho_s and (a, b, c) = (Cx vx, Cy vy, Cz vz); SLAF scales both by T_v; RF
stores its own A_v and lobes per view.
"""

from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from btfcl.compute.device import Device
from btfcl.compute.lm import C_MAX, EXPONENT_MAX, LmResult, exponent
from btfcl.core.directions import DirectionSet
from btfcl.core.errors import BtfclError
from btfcl.core.interpolation import lookup_weights
from btfcl.models.base import HALF_MAX, FittedModel

LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
MAX_LOBES = 4
# starting lobes (direction of C, exponent): specular, retro-reflective, broad forward
# scattering, near-diffuse; start j gives lobe k the seed (j + k) mod 4
SEEDS = (((-1.0, -1.0, 1.0), 30.0), ((1.0, 1.0, 1.0), 8.0), ((-1.0, -1.0, 1.0), 4.0),
         ((0.0, 0.0, 1.0), 1.5))
KINDS = ("half", "float")      # precisions of the colour textures that a fit compares


def check_lobes(lobes: int) -> None:
    if not 1 <= lobes <= MAX_LOBES:
        raise BtfclError(f"lobes must be between 1 and {MAX_LOBES}, got {lobes}")


def luminance(planar: np.ndarray) -> np.ndarray:
    """Y of a planar tile (V, L, 3, n): shape (V, L, n), float32."""
    return np.einsum("vlcn,c->vln", planar, LUMINANCE.astype(np.float32))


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


def starting_lobes(y: np.ndarray, geometry: np.ndarray, lobes: int, start: int) -> np.ndarray:
    """Start ``start`` for luminance data y (S, n): theta (n, 4 K), lobe k from seed
    (start + k) mod 4, each with amplitude peak / K at its peak, where peak is the range of
    Y / lz above its median."""
    ratio = y / geometry[:, 3:4]
    peak = ratio.max(0) - np.median(ratio, axis=0)
    peak = np.maximum(peak, 1e-6 * np.maximum(np.abs(ratio).max(0), 1e-12))
    theta = np.empty((y.shape[1], 4 * lobes))
    for k in range(lobes):
        direction, n = SEEDS[(start + k) % len(SEEDS)]
        size = (peak / lobes) ** (1.0 / n)
        theta[:, 4 * k:4 * k + 3] = size[:, None] * np.array(direction)
        theta[:, 4 * k + 3] = np.log(n / (EXPONENT_MAX - n))
    return theta


def view_lobes(theta: np.ndarray, views: np.ndarray) -> np.ndarray:
    """LAF lobes theta (n, 4K) as per-view lobes on l, (V, n, 4K): (Cx vx, Cy vy, Cz vz, u)."""
    factors = np.ones((len(views), 4 * (theta.shape[1] // 4)))
    for k in range(theta.shape[1] // 4):
        factors[:, 4 * k:4 * k + 3] = views
    return theta[None] * factors[:, None, :]


def exponent_form(theta: np.ndarray) -> np.ndarray:
    """Parameters (..., 4K) with each lobe's u replaced by its exponent n."""
    out = np.array(theta, dtype=np.float64)
    out[..., 3::4] = exponent(out[..., 3::4])
    return out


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


def round_half(x: np.ndarray) -> np.ndarray:
    """x rounded to half floats and back (float64)."""
    return np.asarray(x).astype(np.float16).astype(np.float64)


def colour_candidates(values: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """The colour parameters as exported in each precision, {kind: {name: array}}; the half
    candidates saturate at the half-float range, so their error stays finite (a fit whose
    values exceed it is exported as float, see ``fit_lobe_model``)."""
    return {"half": {k: round_half(np.clip(v, -HALF_MAX, HALF_MAX)) for k, v in values.items()},
            "float": {k: np.asarray(v, np.float32).astype(np.float64)
                      for k, v in values.items()}}


class LobeKernels:
    """``lobe_moments`` and ``lobe_error`` (kernels/lobes.cl) for one lobe count."""

    def __init__(self, device: Device, lobes: int):
        self.device, self.lobes = device, lobes
        self.vw = 8 if device.is_cpu else 1
        program = device.program("lobes", {"VW": self.vw, "LOBES": lobes,
                                            "EXPONENT_MAX": EXPONENT_MAX, "C_MAX": C_MAX})
        self._moments = cl.Kernel(program, "lobe_moments")
        self._error = cl.Kernel(program, "lobe_error")

    def _input(self, array: np.ndarray) -> cl.Buffer:
        mf = cl.mem_flags
        return cl.Buffer(self.device.context, mf.READ_ONLY | mf.COPY_HOST_PTR,
                         hostbuf=np.ascontiguousarray(array, dtype=np.float32))

    def _run(self, kernel, planar: np.ndarray, lobes: np.ndarray, lights: np.ndarray,
             extra: list, planes: int) -> np.ndarray:
        device = self.device
        nv, nl, _, n = planar.shape
        out = np.empty((planes, nv, n) if kernel is self._error else (nv, planes, n), np.float32)
        buffer = cl.Buffer(device.context, cl.mem_flags.WRITE_ONLY, size=out.nbytes)
        local = (1, 1) if device.is_cpu else None
        kernel(device.queue, (n // self.vw, nv), local, self._input(planar), self._input(lobes),
               *extra, self._input(lights), np.int32(nl), np.int32(n), buffer)
        cl.enqueue_copy(device.queue, out, buffer)
        return out.astype(np.float64)

    def moments(self, planar: np.ndarray, lobes: np.ndarray, lights: np.ndarray) -> np.ndarray:
        """Per view the light sums (V, 9, n) for planar data (V, L, 3, n) and per-view lobes
        (V, 4K, n) in exponent form; lights (L, 4) from :func:`light_geometry`."""
        return self._run(self._moments, planar, lobes, lights, [], 9)

    def errors(self, planar: np.ndarray, lobes: np.ndarray, diffuse: np.ndarray,
               albedo: np.ndarray, lights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per view and texel the sums over lights of the RGB error norm and its square,
        (V, n) each, for the model lz (D + A S) with D, A (V, 3, n)."""
        out = self._run(self._error, planar, lobes, lights,
                        [self._input(diffuse), self._input(albedo)], 2)
        return out[0], out[1]


def lobe_sum(lobes: np.ndarray, light: np.ndarray) -> np.ndarray:
    """S = sum_k max(a_k lx + b_k ly + c_k lz, 0)^n_k for lobes (..., K, 4) in exponent form
    and lights (p, 3): shape (p, ...)."""
    base = np.einsum("pj,...kj->p...k", light, lobes[..., :3])
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        values = np.where(base > 0, np.maximum(base, 0) ** lobes[..., 3], 0.0)
    return values.sum(-1)


class LobeDecoder(FittedModel):
    """Reference decoder of the lobe models, through their per-view form.

    Subclasses give, for measured view v, D_v and A_v (h, w, 3) and the lobes on l
    (h, w, K, 4) in exponent form.
    """

    def __init__(self, *args):
        super().__init__(*args)
        self.lobes = int(self.parameters["lobes"])

    def slot(self, texture: str, slot: int, rows: slice, cols: slice) -> np.ndarray:
        t = self.textures[texture]
        return t.layout.get(t.arrays, slot, rows, cols).astype(np.float64)

    @abstractmethod
    def view_terms(self, rows: slice, cols: slice, v: int) -> tuple:
        """(D, A, lobes) of measured view v."""

    def _values(self, terms: tuple, light: np.ndarray) -> np.ndarray:
        diffuse, albedo, lobes = terms
        s = lobe_sum(lobes, light)                                   # (p, h, w)
        return light[:, 2, None, None, None] * (diffuse + albedo * s[..., None])

    def decode(self, rows: slice, cols: slice, views: np.ndarray,
               lights: np.ndarray) -> np.ndarray:
        h, w = rows.stop - rows.start, cols.stop - cols.start
        out = np.empty((len(views), h, w, 3))
        vectors = self.lights.vectors
        for v in np.unique(views):
            pick = np.nonzero(views == v)[0]
            out[pick] = self._values(self.view_terms(rows, cols, int(v)),
                                     vectors[lights[pick]])
        return out

    def render(self, view, light, rows: slice | None = None,
               cols: slice | None = None) -> np.ndarray:
        """BTF(x, v, l) for unit directions: the per-view outputs at the three measured views
        around ``view`` blended with the lookup weights (as the GLSL runtime does), each
        evaluated at ``light`` itself; 0 for a light at or below the horizon."""
        rows = rows or slice(0, self.height)
        cols = cols or slice(0, self.width)
        light = np.asarray(light, dtype=np.float64)
        shape = (rows.stop - rows.start, cols.stop - cols.start, 3)
        if light[2] <= 0:
            return np.zeros(shape)
        ids, weights = lookup_weights(*self.lookup("views"),
                                      np.asarray(view, np.float64)[None])
        out = np.zeros(shape)
        for v, weight in zip(ids[0], weights[0], strict=True):
            if weight > 0:
                out += weight * self._values(self.view_terms(rows, cols, int(v)),
                                             light[None])[0]
        return out


@dataclass
class TileFit:
    """One tile's fit: per precision kind the per-texel eps sums over (v, l) pairs (n,),
    squared-error sums (n,) and texture slots {texture: (slots, n, channels)}; the final LM
    results of its problems, and per texel the status of its problem (n,) (RF: the worst
    over its views; statuses are ordered by severity)."""

    eps: dict[str, np.ndarray]
    squares: dict[str, np.ndarray]
    slots: dict[str, dict[str, np.ndarray]]
    lm: list[LmResult]
    status: np.ndarray


@dataclass(frozen=True)
class TextureSpec:
    """A lobe model texture: slots, channels, whether its precision is chosen (colour) or
    always float (lobe parameters), and what it holds."""

    count: int
    channels: int
    colour: bool
    content: str


def merge_histograms(total: dict, result: LmResult) -> None:
    """Add a result's status and iteration histograms to ``total``."""
    for key, counts in result.histograms().items():
        bucket = total.setdefault(key, {})
        for value, count in counts.items():
            bucket[value] = bucket.get(value, 0) + count


def fit_lobe_model(btf, name: str, parameters: dict, specs: dict[str, TextureSpec],
                   tile_fit, paper_storage: dict, precision: str, tile_shape, timer,
                   progress: bool, log, extra: dict):
    """Run ``tile_fit(planar, texels)`` -> TileFit over the BTF's tiles and assemble the output:
    colour textures in the chosen precision (auto: half unless eps grows by over 1%), lobe
    parameters as float."""
    from btfcl.models.base import ErrorAccumulator, model_output, planar_tile, timed_tiles
    from btfcl.output.model import TextureSet
    from btfcl.output.textures import SlotLayout

    nv, nl, height, width, _ = btf.shape
    layouts = {k: SlotLayout.plan(s.count, height, width, s.channels) for k, s in specs.items()}
    for texture, layout in layouts.items():
        if layout.arrays > 1:
            raise BtfclError(f"{name}: the {texture} texture needs {layout.arrays} texture "
                             "arrays; the lobe runtime reads one; fit a lower resolution")
    arrays = {kind: {k: layout.allocate("float") for k, layout in layouts.items()}
              for kind in KINDS}
    errors = ErrorAccumulator(height, width)
    status = np.zeros((height, width), np.uint8)
    histograms: dict = {}
    largest = 0.0
    for tile in timed_tiles(btf, tile_shape, timer, name.upper(), progress):
        h, w = tile.data.shape[2:4]
        with timer.phase("fit"):
            result = tile_fit(planar_tile(tile.data, 16), h * w)
        for r in result.lm:
            merge_histograms(histograms, r)
        status[tile.rows, tile.cols] = result.status[: h * w].reshape(h, w)
        for kind in KINDS:
            errors.add(kind, tile.rows, tile.cols, result.eps[kind][: h * w].reshape(h, w),
                       result.squares[kind][: h * w].sum(), nv * nl)
            for texture, values in result.slots[kind].items():
                for slot in range(values.shape[0]):
                    layouts[texture].put(arrays[kind][texture], slot, tile.rows, tile.cols,
                                         values[slot, : h * w].reshape(h, w, -1))
        largest = max([largest] + [float(np.abs(result.slots["float"][k]).max(initial=0))
                                   for k, s in specs.items() if s.colour])
    chosen = errors.choose_precision(precision, largest < HALF_MAX)
    textures = {}
    for texture, spec in specs.items():
        data = arrays[chosen][texture]
        kind = chosen if spec.colour else "float"
        dtype = np.float16 if kind == "half" else np.float32
        textures[texture] = TextureSet(layouts[texture], kind,
                                       [a.astype(dtype) for a in data], spec.content)
    report = errors.report(chosen)
    if log:
        status = ", ".join(f"{k} {v}" for k, v in histograms.get("status", {}).items())
        log(f"{name.upper()}({parameters['lobes']} lobes): eps avg {report['eps_avg']:.5g} "
            f"({chosen} colours); LM problems: {status}")
    fit = {**report, "seconds": timer.rounded(), "lm": histograms, **extra}
    output = model_output(btf, name, parameters, textures, paper_storage, fit)
    output.maps["lm_status"] = status
    return output
