"""Error measures between a candidate BTF (a model's output or other data) and a reference.

The paper's error (Meseth 2003, section 4.1) per texel x is

    eps(x) = mean over measured (v, l) of || BTF(x, v, l) - M(x, v, l) ||_2  (norm over RGB),

on linear values in the source's scale; it is reported as average, minimum and maximum over
texels. Beside it: RMSE over all values, PSNR with the reference's maximum as peak, and the mean
CIEDE2000 colour difference (:mod:`btfcl.core.ciede2000`, float32) after scaling both so that
the reference's 99.9th-percentile luminance is 1.

Everything is accumulated tile by tile in float64, so memory stays bounded and the result does
not depend on the tile size. The luminance percentile and CIEDE2000 use every texel up to
``SAMPLE_CAP`` (view, light, texel) samples and a fixed texel stride beyond, chosen from the
texel index alone.
"""

from __future__ import annotations

import itertools
import math
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from btfcl.core.btf import Btf
from btfcl.core.ciede2000 import delta_e_2000
from btfcl.core.colorspace import luminance
from btfcl.core.errors import BtfclError, ShapeError
from btfcl.core.threads import BackgroundThread, on_every_core, usable_cores

SAMPLE_CAP = 2**22
EVALUATION_TILE_BYTES = 32 * 2**20   # float32 bytes per tile; float64 work arrays are larger
LUMINANCE_QUANTILE = 0.999
CIEDE_BLOCK = 2**18         # colour pairs converted and compared at a time
TAIL_QUANTILE = 0.999       # the per-sample error's tail reported beside its maximum
TAIL_MANTISSA_BITS = 7      # its histogram's bins: 2^7 to an octave, at most 0.8% wide
_TAIL_SHIFT = 23 - TAIL_MANTISSA_BITS      # a float32's bits to its bin: a shift
_TAIL_BINS = 2 ** (31 - _TAIL_SHIFT)         # bins of the float32 magnitudes, +0 to NaN
_TAIL_INFINITY = 0x7F800000 >> _TAIL_SHIFT  # the bin of float32 infinity


class NonFiniteError(BtfclError):
    """NaN or infinite values in data that is being evaluated."""


@dataclass
class ErrorReport:
    """Errors of a candidate against a reference; scalars are in the source's value scale."""

    eps_map: np.ndarray          # (H, W) per-texel eps
    rmse: float
    psnr_db: float               # inf when the candidate equals the reference
    peak: float                  # the reference's maximum value
    ciede2000_mean: float | None
    luminance_scale: float | None  # factor applied before CIEDE2000
    samples: int                 # values compared (V * L * H * W * 3)
    ciede2000_samples: int
    error_tail: float            # TAIL_QUANTILE of the per-sample RGB error norm (to 0.8%)
    error_max: float             # the largest per-sample RGB error norm

    @property
    def eps_avg(self) -> float:
        return float(self.eps_map.mean())

    @property
    def eps_min(self) -> float:
        return float(self.eps_map.min())

    @property
    def eps_max(self) -> float:
        return float(self.eps_map.max())

    def to_dict(self) -> dict:
        """JSON-ready summary; ``psnr_db`` is null when the two are identical."""
        return {
            "eps_avg": self.eps_avg, "eps_min": self.eps_min, "eps_max": self.eps_max,
            "rmse": self.rmse,
            "psnr_db": self.psnr_db if math.isfinite(self.psnr_db) else None,
            "peak": self.peak, "ciede2000_mean": self.ciede2000_mean,
            "luminance_scale": self.luminance_scale, "samples": self.samples,
            "ciede2000_samples": self.ciede2000_samples,
            "sample_error_p999": self.error_tail, "sample_error_max": self.error_max,
            "texels": int(self.eps_map.size),
        }

    def table(self) -> str:
        """A short human-readable table."""
        rows = [
            ("eps avg / min / max", f"{self.eps_avg:.6g} / {self.eps_min:.6g} / "
                                    f"{self.eps_max:.6g}"),
            ("sample error 99.9% / max", f"{self.error_tail:.6g} / {self.error_max:.6g}"),
            ("RMSE", f"{self.rmse:.6g}"),
            ("PSNR", "inf (identical)" if not math.isfinite(self.psnr_db)
             else f"{self.psnr_db:.2f} dB (peak {self.peak:.4g})"),
            ("mean CIEDE2000", "skipped" if self.ciede2000_mean is None
             else f"{self.ciede2000_mean:.4g} ({self.ciede2000_samples} samples)"),
            ("texels", f"{self.eps_map.shape[0]} x {self.eps_map.shape[1]}"),
        ]
        width = max(len(name) for name, _ in rows)
        return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


def check_compatible(candidate: Btf, reference: Btf) -> None:
    """ShapeError unless both have the same shape and direction sets."""
    if candidate.shape != reference.shape:
        raise ShapeError(f"candidate has shape {candidate.shape} but the reference has "
                         f"{reference.shape} (V, L, H, W, 3)")
    for what, a, b in (("view", candidate.views, reference.views),
                       ("light", candidate.lights, reference.lights)):
        if not a.same_as(b):
            raise ShapeError(f"candidate and reference have different {what} directions")


def check_finite(tile: np.ndarray, rows: slice, cols: slice, what: str,
                 hint: str = "") -> None:
    """NonFiniteError naming the count and the first bad texel and direction pair."""
    # one pass and no mask: a sum is finite unless a value is not (or the sum overflows,
    # which the mask then tells apart); in float32 it goes at memory speed
    if math.isfinite(float(np.sum(tile, dtype=np.result_type(tile.dtype, np.float32)))):
        return
    bad = ~np.isfinite(tile)
    if bad.any():
        v, li, r, c, _ = (int(i[0]) for i in np.nonzero(bad))
        raise NonFiniteError(
            f"{what} has {int(bad.sum())} NaN or infinite values in texels rows "
            f"{rows.start}..{rows.stop - 1}, cols {cols.start}..{cols.stop - 1}; the first at "
            f"texel (row {rows.start + r}, col {cols.start + c}), view {v}, light {li}{hint}"
        )


def error_norms(difference: np.ndarray) -> tuple[np.ndarray, float]:
    """The RGB error norm of each sample of candidate - reference ``difference`` (RGB last)
    and the sum of all squared differences; squares in ``difference``'s precision (float64
    where float32 ones overflow), their sum in float64."""
    channels = difference.shape[-1]
    squares = np.square(difference).reshape(-1, channels)
    # the channels summed by a matrix-vector product: one pass, where adding strided
    # channels takes three (24.6 against 28.9 ms on a 32² tile of 81 x 81 pairs)
    squared = (squares @ np.ones(channels, squares.dtype)).reshape(difference.shape[:-1])
    total = float(squared.sum(dtype=np.float64))
    if not math.isfinite(total):          # float32 squares overflowed: take them in float64
        squared = np.einsum("...c,...c->...", difference, difference, dtype=np.float64)
        total = float(squared.sum())
    return np.sqrt(squared, out=squared), total


def error_sums(difference: np.ndarray, pair_axes) -> tuple[np.ndarray, float]:
    """The parts of the paper's eps for candidate - reference ``difference`` (RGB last): the
    sums of the RGB error norm over ``pair_axes`` (the (view, light) pairs), per texel, and
    the sum of all squared differences (:func:`error_norms`), sums in float64."""
    norms, total = error_norms(difference)
    return norms.sum(axis=pair_axes, dtype=np.float64), total


class ErrorTail:
    """Counts of per-sample errors on bins of their float32 values, each octave [2^e, 2^(e+1))
    cut into 2^TAIL_MANTISSA_BITS equal bins (the float's exponent and leading mantissa
    bits, so that binning is a shift of its bits), and their exact maximum: a quantile is
    read as its bin's upper edge, at most one bin (2^-TAIL_MANTISSA_BITS of the value, 0.8%)
    above the exact value for values from 2^-126 (float32's normal range; below, zero
    included, the bins are 2^-133 wide), without keeping the samples."""

    def __init__(self):
        self.counts = np.zeros(_TAIL_BINS, np.int64)
        self.maximum = 0.0

    def add(self, errors: np.ndarray) -> None:
        """Count ``errors`` (>= 0, -0.0 counting as 0; not NaN; any shape and float dtype;
        a float64 beyond float32's range in the bin of infinity, which reads as the
        maximum)."""
        if not errors.size:
            return
        # a float64 moves by at most half a float32 step in the cast: at worst onto the
        # edge of the next bin, so a quantile stays an upper bound of the exact value
        with np.errstate(over="ignore"):                  # beyond float32: infinity
            bits = np.asarray(errors, np.float32).reshape(-1).view(np.uint32)
        found = np.bincount(np.right_shift(bits, _TAIL_SHIFT, dtype=np.intp),
                            minlength=2 * _TAIL_BINS)
        self.counts += found[:_TAIL_BINS] + found[_TAIL_BINS:]   # -0.0 (sign bit) as 0
        self.maximum = max(self.maximum, float(errors.max()))

    def merge(self, other: ErrorTail) -> None:
        """Count the errors ``other`` counted too."""
        self.counts += other.counts
        self.maximum = max(self.maximum, other.maximum)

    def quantile(self, q: float) -> float:
        """An upper bound within one bin of the ``q`` quantile of the errors counted (0 when
        none were)."""
        total = int(self.counts.sum())
        if total == 0:
            return 0.0
        index = int(np.searchsorted(np.cumsum(self.counts), q * total))
        if index + 1 >= _TAIL_INFINITY:        # the open-ended top bin
            return self.maximum
        # the bin's upper edge: the float32 whose bits begin the next bin
        edge = float(np.array((index + 1) << _TAIL_SHIFT, np.uint32).view(np.float32))
        return min(edge, self.maximum)


def _stride(btf: Btf, cap: int) -> int:
    per_texel = btf.shape[0] * btf.shape[1]
    return max(1, math.ceil(per_texel * btf.height * btf.width / cap))


def _subsample(tile: np.ndarray, rows: slice, cols: slice, width: int, stride: int):
    """Texels of the tile whose flat index is a multiple of ``stride``: (V, L, n, 3)."""
    r = np.arange(rows.start, rows.stop)[:, None]
    c = np.arange(cols.start, cols.stop)[None, :]
    keep = ((r * width + c) % stride) == 0
    return tile[:, :, keep]


@dataclass
class _SlabErrors:
    """The error measures of a slab of a tile's views: per texel the sums of the RGB error
    norms and the samples compared (h, w), the sum of squared differences, the largest
    reference value (-inf where none is valid), and the norms' tail."""

    eps_sum: np.ndarray
    counts: np.ndarray
    squared: float
    peak: float
    tail: ErrorTail


def _compare_slab(ref: np.ndarray, cand: np.ndarray, masked: bool) -> _SlabErrors:
    """Reference and candidate (v, L, h, w, 3) float32 compared: float32 differences,
    float64 sums. Masked reference samples (non-finite, with ``masked``) count for nothing;
    a non-finite sum is returned as it is, for the caller to name the bad values."""
    if masked:
        valid = np.isfinite(ref).all(axis=-1)                  # (v, L, h, w)
        ref = np.where(valid[..., None], ref, cand)            # masked: no difference
        counts = valid.sum(axis=(0, 1))
    else:
        valid = None
        counts = np.full(ref.shape[2:4], ref.shape[0] * ref.shape[1])
    norms, squared = error_norms(cand - ref)
    tail = ErrorTail()
    if not math.isnan(squared):      # NaN: bad values, named by the caller; inf: overflow
        tail.add(norms if valid is None else norms[valid])
    if valid is None:
        peak = float(ref.max())
    else:
        peak = float(ref[valid].max()) if valid.any() else -np.inf
    return _SlabErrors(norms.sum(axis=(0, 1), dtype=np.float64), counts, squared, peak, tail)


def _compare_tile(ref: np.ndarray, cand: np.ndarray, rows: slice, cols: slice, masked: bool,
                  threads: ThreadPoolExecutor) -> list[_SlabErrors]:
    """One tile's reference and candidate (V, L, h, w, 3) compared in slabs of views, one
    per core, on ``threads`` (NumPy releases the GIL). The data are checked for non-finite
    values only where a sum is not finite (a NaN or infinity in either makes it so), so
    that the check costs no pass of its own."""
    parts = on_every_core(lambda views: _compare_slab(ref[views], cand[views], masked),
                          len(ref), threads)
    if not all(math.isfinite(part.squared) for part in parts):
        check_finite(cand, rows, cols, "the candidate")
        if not masked:
            check_finite(ref, rows, cols, "the reference",
                         "; --mask-nonfinite leaves such samples out")
    return parts


def evaluation_tile_shape(candidate: Btf, reference: Btf) -> tuple[int, int]:
    """Tiles of EVALUATION_TILE_BYTES aligned to the chunks of whichever input is stored in
    chunks (the reference's where both are): a store read in tiles of another shape would
    decode each chunk several times."""
    chunked = candidate if (getattr(candidate.source, "chunks", None)
                            and not getattr(reference.source, "chunks", None)) else reference
    return chunked.default_tile_shape(EVALUATION_TILE_BYTES)


def evaluate(candidate: Btf, reference: Btf, tile_shape: tuple[int, int] | None = None,
             ciede2000: bool = True, progress: bool = False, masked: bool = False) -> ErrorReport:
    """Compare ``candidate`` with ``reference`` texel tile by texel tile. With ``masked``,
    reference samples whose RGB is not finite are left out of every measure (a texel's eps
    averages its finite samples; a texel without any has eps 0).

    Raises
    ------
    ShapeError
        Different shapes or direction sets.
    NonFiniteError
        NaN or infinite values in the candidate, or (unless ``masked``) in the reference.
    """
    check_compatible(candidate, reference)
    # the threads below fill the cores; BLAS threads of their own (the decoders' small
    # products) would only spin beside them
    with threadpool_limits(limits=1, user_api="blas"):
        return _evaluate(candidate, reference, tile_shape, ciede2000, progress, masked)


def _evaluate(candidate: Btf, reference: Btf, tile_shape: tuple[int, int] | None,
              ciede2000: bool, progress: bool, masked: bool) -> ErrorReport:
    height, width = reference.height, reference.width
    eps_map = np.zeros((height, width))
    squared, compared = 0.0, 0
    peak = -np.inf
    scale = None
    stride = _stride(reference, SAMPLE_CAP)
    tile_shape = tile_shape or evaluation_tile_shape(candidate, reference)
    # CIEDE2000 pairs: a texel stride's sample, gathered in the one pass over the data;
    # the luminance scale comes from the same sample's reference values
    sampled_ref: list[np.ndarray] = []
    sampled_cand: list[np.ndarray] = []
    tail = ErrorTail()
    grid = reference.tile_grid(tile_shape)

    def read(btf: Btf, index: int) -> np.ndarray:
        return np.asarray(btf.read(*grid[index]), np.float32)

    # the next tile is read from each (a model decoded) in a thread of its own while this
    # one is compared, in slabs of views on every core
    cores = usable_cores()
    with BackgroundThread("btfcl reference reader") as reference_reader, \
            BackgroundThread("btfcl candidate reader") as candidate_reader, \
            ThreadPoolExecutor(cores) as threads:

        def submit(index: int) -> tuple[Future, Future]:
            return (reference_reader.submit(read, reference, index),
                    candidate_reader.submit(read, candidate, index))

        pending = submit(0)
        for index, (rows, cols) in enumerate(tqdm(grid, desc="evaluating", unit="tile",
                                                  disable=not progress, leave=False)):
            ref, cand = (future.result() for future in pending)
            if index + 1 < len(grid):
                pending = submit(index + 1)
            if ciede2000:                # before masking: masked samples stay non-finite
                sampled_ref.append(_subsample(ref, rows, cols, width, stride).reshape(-1, 3))
                sampled_cand.append(_subsample(cand, rows, cols, width, stride).reshape(-1, 3))
            slabs = _compare_tile(ref, cand, rows, cols, masked, threads)
            counts = sum(slab.counts for slab in slabs)
            eps_map[rows, cols] = sum(slab.eps_sum for slab in slabs) / np.maximum(counts, 1)
            squared += sum(slab.squared for slab in slabs)
            compared += int(counts.sum())
            peak = max(peak, *(slab.peak for slab in slabs))
            for slab in slabs:
                tail.merge(slab.tail)
    delta_mean, delta_count = None, 0
    if ciede2000:
        a, b = np.concatenate(sampled_ref), np.concatenate(sampled_cand)
        y = luminance(a.astype(np.float64))
        y = float(np.quantile(y[np.isfinite(y)], LUMINANCE_QUANTILE))
        scale = 1.0 / y if y > 0 else 1.0
        keep = np.isfinite(a).all(axis=-1)           # masked samples are left out
        a, b = a[keep], b[keep]
        delta_count = len(a)
        if delta_count:      # in blocks (the temporaries stay small) on every core
            starts = range(0, delta_count, CIEDE_BLOCK)

            def block_sums(blocks: slice) -> list[float]:
                return [float(np.sum(delta_e_2000(a[i:i + CIEDE_BLOCK] * scale,
                                                  b[i:i + CIEDE_BLOCK] * scale),
                                     dtype=np.float64))
                        for i in starts[blocks]]

            # summed in block order, whatever the number of cores
            sums = itertools.chain.from_iterable(on_every_core(block_sums, len(starts)))
            delta_mean = sum(sums) / delta_count
    samples = 3 * compared
    rmse = math.sqrt(squared / max(samples, 1))
    psnr = math.inf if rmse == 0 else 20.0 * math.log10(max(peak, 1e-30) / rmse)
    return ErrorReport(
        eps_map=eps_map, rmse=rmse, psnr_db=psnr, peak=peak,
        ciede2000_mean=delta_mean,
        luminance_scale=scale, samples=samples, ciede2000_samples=delta_count,
        error_tail=tail.quantile(TAIL_QUANTILE), error_max=tail.maximum,
    )
