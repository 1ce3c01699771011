"""Per-view PCA (Sattler et al. 2003): for each measured view v, the L x (H W 3) matrix of
light images is approximated by its mean image and C Eigen-Textures,

    BTF(x, v, l) ~ m_v(x) + sum_c alpha_c(v, l) E_c(x, v).

Fitting streams texel tiles twice: pass 1 accumulates per view the L x L Gram matrix of the
centred light images (OpenCL, float32 partial sums combined in float64); the host takes its
C leading eigenvectors in float64 as the weights alpha (orthonormal over lights); pass 2
projects the data onto them to get the Eigen-Textures (OpenCL) and measures the error of
the float and the half-rounded model (``kernels/pca.cl``). Tiles are handled in a planar
layout (V, L, RGB, texels), which lets the error kernel vectorise over texels.

Textures: ``eigen`` slots (RGB), slot ``v * (C + 1)`` the mean image of view v and slot
``v * (C + 1) + c`` (c >= 1) Eigen-Texture c; ``weights`` table (RGBA), per view v a block of
1 + L ceil(C / 4) entries from ``v * (L * ceil(C / 4) + 1)``: (the scale of its mean image,
0, 0, 0), then entry ``1 + l * ceil(C / 4) + q`` of the block holding alpha_{4q..4q+3}(v, l)
(components counted from 0) times those Eigen-Textures' scales. Stored as half or float,
every scale is 1; stored as ``snorm8`` (signed normalised 8-bit codes), a slot's code k
stands for k / 127 of its scale: the largest |m_v| for a mean image, 4 times the RMS of
Eigen-Texture c over the texels (from its eigenvalue) for the others, values beyond clamped;
the error pass measures the model as stored each way.
"""

from __future__ import annotations

import math

import numpy as np
import pyopencl as cl

from btfcl.compute.device import Device
from btfcl.compute.gemm import Gemm
from btfcl.core.btf import Tile
from btfcl.core.errors import BtfclError
from btfcl.core.memory import is_aligned
from btfcl.core.precision import (
    SNORM_KINDS,
    largest_magnitude,
    snorm_codes,
    snorm_multipliers,
    snorm_values,
    stored,
)
from btfcl.core.threads import on_every_core
from btfcl.models.decoder import FittedModel, computing_dtype
from btfcl.models.fitter import (
    FitRun,
    ModelFitter,
    TilePart,
    TileWork,
    Timer,
    planar_images,
    planar_tile,
)
from btfcl.models.spec import LIGHTS, SIZE, GlslSide, ModelSpec, Option, Texture, parameter
from btfcl.output.model import TextureSet
from btfcl.output.textures import SlotLayout, TableLayout

GRAM_SPLIT = 512     # fastest measured here for 81 x 81 Gram matrices (2x split 2048)
SIGMAS = 4.0         # an 8-bit Eigen-Texture spans this many RMS (the least eps measured here)


def storage(parameters: dict, shape: tuple[int, ...]) -> dict:
    """Values and bytes per texel by the paper's rule (Table 2): the Eigen-Textures only,
    one byte each; the mean images and the weight table alpha(v, l) are not counted."""
    values = shape[0] * parameters["components"] * 3
    return {"paper_values_per_texel": values, "paper_bytes_per_texel": values}


def check(options: dict, shape: tuple[int, ...]) -> None:
    """BtfclError for more components than the data has lights."""
    if options["components"] > shape[1]:
        raise BtfclError(f"{options['components']} PCA components, but the data has "
                         f"{shape[1]} measured lights; use at most that many")


def _layouts(components: int, views: int, lights: int, height: int,
             width: int) -> tuple[SlotLayout, TableLayout]:
    slots = SlotLayout.plan(views * (components + 1), height, width, 3)
    table = TableLayout.plan(views * (lights * math.ceil(components / 4) + 1), 4)
    return slots, table


class _Projection:
    """``pca_project`` (kernels/pca.cl): a planar tile's slots (the mean image, then the
    Eigen-Textures), and per texel the error of the model stored as float, as half and as
    8-bit codes of ``scales`` (V, C + 1: the mean image's, then each Eigen-Texture's)."""

    def __init__(self, gemm: Gemm, components: int, basis: np.ndarray, scales: np.ndarray):
        self.device, self.vw, self.components = gemm.device, gemm.vw, components
        self.padded = -(-components // 4) * 4
        program = self.device.program("pca", {"VW": self.vw, "COMPONENTS": self.padded})
        self.kernel = cl.Kernel(program, "pca_project")
        padded = np.zeros((*basis.shape[:2], self.padded), dtype=np.float32)
        padded[..., :components] = basis
        mf = cl.mem_flags
        self.basis = cl.Buffer(self.device.context, mf.READ_ONLY | mf.COPY_HOST_PTR,
                               hostbuf=padded)
        multipliers = np.zeros((basis.shape[0], self.padded + 1), dtype=np.float32)
        multipliers[:, :components + 1] = snorm_multipliers(scales)
        self.multipliers = cl.Buffer(self.device.context, mf.READ_ONLY | mf.COPY_HOST_PTR,
                                     hostbuf=multipliers)

    def __call__(self, planar: np.ndarray) -> tuple[np.ndarray, dict]:
        """Slots (V, C + 1, 3, n): the mean image, then the Eigen-Textures; and
        {"float" | "half" | "snorm8": (eps summed over (v, l) per texel (n,), squared errors
        summed per texel (n,))}."""
        device, mf = self.device, cl.mem_flags
        nv, nl, _, n = planar.shape
        slots = np.empty((nv, self.padded + 1, 3, n), np.float32)
        errors = np.empty((6, nv, n), np.float32)
        slot_buffer = cl.Buffer(device.context, mf.WRITE_ONLY, size=slots.nbytes)
        error_buffer = cl.Buffer(device.context, mf.WRITE_ONLY, size=errors.nbytes)
        # where the profile says so (CPUs), the kernel reads an aligned tile in place (its
        # vector loads need the alignment); others are copied to a buffer of the device's
        in_place = device.profile.host_pointer and is_aligned(planar)
        host = mf.USE_HOST_PTR if in_place else mf.COPY_HOST_PTR
        data = cl.Buffer(device.context, mf.READ_ONLY | host, hostbuf=planar)
        # (the CPU profile's work-group of one: PoCL keeps every work-item's private arrays,
        # the Eigen-Texture accumulators, on one stack, which a large group overflows)
        device.launch(self.kernel, (n // self.vw, nv), data, self.basis, self.multipliers,
                      np.int32(nl), np.int32(n), slot_buffer, error_buffer)
        cl.enqueue_copy(device.queue, slots, slot_buffer)
        cl.enqueue_copy(device.queue, errors, error_buffer)
        sums = errors.sum(axis=1, dtype=np.float64)
        residuals = {"float": (sums[0], sums[1]), "half": (sums[2], sums[3]),
                     "snorm8": (sums[4], sums[5])}
        return slots[:, : self.components + 1], residuals


def leading_eigenvectors(gram: np.ndarray, components: int) -> tuple[np.ndarray, np.ndarray]:
    """Per view, the ``components`` leading eigenvalues (V, C) and unit eigenvectors (V, L, C)
    of symmetric matrices (V, L, L), each vector's largest-magnitude entry made positive."""
    values, vectors = np.linalg.eigh(gram)
    values = values[:, ::-1][:, :components]
    vectors = vectors[:, :, ::-1][:, :, :components]
    largest = np.take_along_axis(vectors, np.abs(vectors).argmax(axis=1)[:, None, :], axis=1)
    return np.maximum(values, 0.0), vectors * np.where(largest < 0, -1.0, 1.0)


class GramWork(TileWork):
    """A tile's share of the Gram pass: per view the largest magnitude of its mean image
    (V,), the 8-bit mean images' scale, and the Gram matrix of its centred light images
    (V, L, L), float32 partial products summed in float64. (The mean images themselves
    come from the projection.)"""

    def build(self, device: Device) -> Gemm:
        return Gemm(device)

    def __call__(self, tile: Tile, device: Device, timer: Timer) -> tuple:
        nv, nl = tile.data.shape[:2]
        with timer.phase("gram"):
            x = tile.data.reshape(nv, nl, -1)       # column order does not matter here
            mean = x.mean(axis=1, dtype=np.float32)    # L terms: float32 rounding only
            gram = self.built(device).nt(x, split=GRAM_SPLIT, offsets=mean)
        return np.abs(mean).max(axis=1), gram


class ProjectionWork(TileWork):
    """A tile's slots, planar as the kernel writes them (V, C + 1, 3, n; its first h w
    columns are its texels, in row order): its mean images and its Eigen-Textures on the
    basis alpha (V, L, C); and its errors as float, half and 8-bit model (8-bit ``scales``
    (V, C + 1)). The slots are contiguous, so a cluster worker sends them as they are (the
    kernel's own array where C is a multiple of 4, else a copy without the padding)."""

    def __init__(self, basis: np.ndarray, scales: np.ndarray):
        self.basis, self.scales = basis, scales

    def build(self, device: Device) -> _Projection:
        return _Projection(Gemm(device), self.basis.shape[2], self.basis, self.scales)

    def __call__(self, tile: Tile, device: Device, timer: Timer) -> TilePart:
        project = self.built(device)
        h, w = tile.data.shape[2:4]
        with timer.phase("projection"):
            slots, residuals = project(planar_tile(tile.data, project.vw, self.scratch))
        errors = {kind: (residuals[kind][0][: h * w].reshape(h, w),
                         float(residuals[kind][1][: h * w].sum())) for kind in SNORM_KINDS}
        return TilePart(errors, np.ascontiguousarray(slots))


class PcaFitter(ModelFitter):
    """Per-view PCA for the fit driver: the Gram pass and the eigenproblems in
    :meth:`prepare`, the projection and its errors per tile."""

    main_pass = "PCA 2/2 projection"
    mip_rule = "filtered"
    kinds = SNORM_KINDS

    def __init__(self, run: FitRun, options: dict):
        super().__init__(run, options)
        nv, nl, height, width, _ = run.btf.shape
        self.components = options["components"]
        self.slots, self.table = _layouts(self.components, nv, nl, height, width)
        self.eigen = self.slots.allocate("float")
        self.stride = self.components + 1

    def prepare(self) -> None:
        nv, nl = self.run.btf.shape[:2]
        gram = np.zeros((nv, nl, nl))
        # the tiles' matrices are added in grid order, whatever order the tiles finish in,
        # so the float64 sum (and the fit) does not depend on where they ran
        order = {(rows.start, cols.start): index for index, (rows, cols)
                 in enumerate(self.run.btf.tile_grid(self.run.tile_shape))}
        waiting, added = {}, 0
        self.scales = np.zeros((nv, self.stride))       # the mean's, then each texture's
        for rows, cols, (largest, partial) in self.run.map_tiles(GramWork(), "PCA 1/2 Gram"):
            waiting[order[rows.start, cols.start]] = partial
            while added in waiting:
                gram += waiting.pop(added)
                added += 1
            np.maximum(self.scales[:, 0], largest, out=self.scales[:, 0])
        with self.run.timer.phase("eigen"):
            self.eigenvalues, self.basis = leading_eigenvectors(gram, self.components)
        _, _, height, width, _ = self.run.btf.shape
        self.scales[:, 1:] = SIGMAS * np.sqrt(self.eigenvalues / (height * width * 3))

    def tile_work(self) -> ProjectionWork:
        return ProjectionWork(self.basis, self.scales)

    def keep(self, rows: slice, cols: slice, values: np.ndarray) -> None:
        # every slot of the views, the mean images included: the projection's, with which
        # its 8-bit errors were measured
        images = planar_images(values, rows.stop - rows.start, cols.stop - cols.start)

        def keep_views(views: slice) -> None:     # a gigabyte per fit: slabs on every core
            slots = np.arange(views.start * self.stride, views.stop * self.stride)
            self.slots.put_many(self.eigen, slots, rows, cols,
                                images[views].reshape(-1, *images.shape[2:]))

        on_every_core(keep_views, images.shape[0], nbytes=images.nbytes)

    def largest(self) -> float:
        return largest_magnitude(*self.eigen)

    def slot_scales(self, precision: str) -> np.ndarray:
        """The value 1 of each slot (V, C + 1) in textures of ``precision``."""
        return self.scales if precision == "snorm8" else np.ones_like(self.scales)

    def stored_slots(self, arrays: list[np.ndarray], layout: SlotLayout,
                     precision: str) -> list[np.ndarray]:
        """Eigen slots ``arrays`` (float, in ``layout``: level 0's or a mip level's) as a
        texture of ``precision`` stores them."""
        if precision != "snorm8":
            return [stored(a, precision) for a in arrays]
        codes = layout.allocate(precision)
        everywhere = slice(0, layout.height), slice(0, layout.width)
        for slot, scale in enumerate(self.scales.ravel()):
            layout.put(codes, slot, *everywhere,
                       snorm_codes(layout.get(arrays, slot, *everywhere), scale))
        return codes

    def textures(self, precision: str) -> dict[str, TextureSet]:
        nv, nl = self.run.btf.shape[:2]
        table = self.table
        quads = math.ceil(self.components / 4)
        scales = self.slot_scales(precision)
        blocks = np.zeros((nv, 1 + nl * quads, 4))        # per view: mean scale, alpha
        blocks[:, 0, 0] = scales[:, 0]
        alpha = np.zeros((nv, nl, quads * 4))
        alpha[:, :, :self.components] = self.basis * scales[:, None, 1:]
        blocks[:, 1:] = alpha.reshape(nv, nl * quads, 4)
        entries = blocks.reshape(-1, 4)
        return {
            "eigen": TextureSet(self.slots, precision,
                                self.stored_slots(self.eigen, self.slots, precision),
                                "slot v*(C+1): mean image of view v; v*(C+1)+c: Eigen-Texture c"),
            "weights": TextureSet(table, "float", [table.pack(entries, "float")],
                                  "per view v from entry v*(L*ceil(C/4)+1): its mean image's "
                                  "scale, then entry 1+l*ceil(C/4)+q: alpha_{4q..4q+3}(v, l) "
                                  "times those Eigen-Textures' scales"),
        }

    def level_slots(self, arrays: list[np.ndarray], layout: SlotLayout,
                    precision: str) -> list[np.ndarray]:
        return self.stored_slots(arrays, layout, precision)

    def summary(self, precision: str) -> dict:
        summary = {"eigenvalues": self.eigenvalues.tolist()}
        if precision == "snorm8":
            summary["scales"] = self.scales.tolist()
        return summary


class PcaModel(FittedModel):
    """Reference decoder of a per-view PCA output."""

    def __init__(self, *args):
        super().__init__(*args)
        self.components = int(self.parameters["components"])
        eigen = self.textures["eigen"]
        self._slots, self._eigen = eigen.layout, eigen.arrays
        self._precision = eigen.precision
        table = self.textures["weights"]
        nv, nl = len(self.views), len(self.lights)
        blocks = table.layout.unpack(table.arrays[0]).astype(np.float64).reshape(nv, -1, 4)
        alpha = blocks[:, 1:].reshape(nv, nl, -1)[:, :, :self.components]
        mean = np.broadcast_to(blocks[:, :1, :1], (nv, nl, 1))
        self._weights = np.concatenate([mean, alpha], axis=2)        # (V, L, C + 1)

    def decode(self, rows: slice, cols: slice, views: np.ndarray, lights: np.ndarray,
               out: np.ndarray | None = None) -> np.ndarray:
        stride = self.components + 1
        h, w = rows.stop - rows.start, cols.stop - cols.start
        out = np.empty((len(views), h, w, 3)) if out is None else out
        dtype = computing_dtype(out)
        weights = self._weights.astype(dtype, copy=False)
        unique = np.unique(views)

        def decode_views(part: slice) -> None:
            for v in unique[part]:
                pick = np.nonzero(views == v)[0]
                images = np.stack([self._slots.get(self._eigen, v * stride + c, rows, cols)
                                   for c in range(stride)])                 # (C+1, h, w, 3)
                images = snorm_values(images, dtype) if self._precision == "snorm8" \
                    else images.astype(dtype, copy=False)
                values = weights[v, lights[pick]] @ images.reshape(stride, -1)
                out[pick] = values.reshape(len(pick), h, w, 3)

        # views are independent: slabs of them on every core (NumPy releases the GIL)
        on_every_core(decode_views, len(unique), nbytes=out.nbytes)
        return out


SPEC = ModelSpec(
    name="pca", title="per-view PCA", fitter=PcaFitter, decoder=PcaModel,
    options=(Option("components", int, 16, "Eigen-Textures per view", low=1),),
    storage=storage, label=lambda options: f"pca {options['components']}", check=check,
    glsl=GlslSide(function="btf_pca",
                  snippets=("btf_texture.glsl", "btf_directions.glsl", "btf_pca.glsl"),
                  textures=(Texture("eigen", arrays_macro="BTF_PCA_ARRAYS"),
                            Texture("weights")),
                  directions=("views", "lights"),
                  scalars=(SIZE, parameter("components", "components"), LIGHTS)),
    trials=tuple({"components": c} for c in (2, 4, 8, 16)), trial_texels=4096)
