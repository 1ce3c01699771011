"""Area filtering of texels (a box filter): the lower resolutions a scene asks for and the
mip levels of a fit, read from a BTF in blocks of bounded size so that a large one is never
held in memory whole."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from btfcl.core.btf import ArraySource, Btf
from btfcl.core.errors import ShapeError

READ_BYTES = 64 * 2**20     # float32 bytes of source read at a time


def area_weights(source: int, target: int) -> np.ndarray:
    """(target, source) matrix averaging ``source`` samples into ``target`` equal cells,
    fractional overlaps weighted by length (a box filter); rows sum to 1."""
    if not 1 <= target <= source:
        raise ShapeError(f"cannot filter {source} texels down to {target}")
    edges = np.arange(target + 1) * (source / target)
    lows, highs = edges[:-1, None], edges[1:, None]
    cells = np.arange(source)[None, :]
    overlap = np.clip(np.minimum(highs, cells + 1) - np.maximum(lows, cells), 0.0, None)
    return overlap / overlap.sum(axis=1, keepdims=True)


class AreaFiltered:
    """A texel source at ``resolution`` (height, width) whose texels are area averages of
    ``btf``'s. ``part(rows, cols)`` reads the source texels as (V', L', h, w, 3) float32 at
    the directions kept (default: all of them, ``directions`` = (V', L'))."""

    def __init__(self, btf: Btf, resolution: tuple[int, int],
                 part: Callable[[slice, slice], np.ndarray] | None = None,
                 directions: tuple[int, int] | None = None):
        height, width = resolution
        if height > btf.height or width > btf.width:
            raise ShapeError(f"resolution {height} x {width} exceeds the source's "
                             f"{btf.height} x {btf.width} texels; btfcl filters down only")
        self.btf = btf
        self.part = part or btf.read
        self.row_weights = area_weights(btf.height, height)
        self.col_weights = area_weights(btf.width, width)
        self._shape = (*(directions or btf.shape[:2]), height, width, 3)

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        return self._shape

    def read(self, rows: slice, cols: slice) -> np.ndarray:
        """float32 (V', L', rows, cols, 3): texels (rows, cols) at the target resolution."""
        factors = (self.btf.height // self._shape[2], self.btf.width // self._shape[3])
        if factors[0] * self._shape[2] == self.btf.height and \
                factors[1] * self._shape[3] == self.btf.width:
            return self._block_means(rows, cols, *factors)
        wr, wc = self.row_weights[rows], self.col_weights[cols]
        used_rows, used_cols = np.flatnonzero(wr.any(axis=0)), np.flatnonzero(wc.any(axis=0))
        first_row, last_row = int(used_rows[0]), int(used_rows[-1]) + 1
        first_col, last_col = int(used_cols[0]), int(used_cols[-1]) + 1
        # the source is read in blocks of at most READ_BYTES: it has all V x L directions
        per_texel = self.btf.shape[0] * self.btf.shape[1] * 3 * 4
        block_cols = max(1, min(last_col - first_col, READ_BYTES // per_texel))
        block_rows = max(1, READ_BYTES // (per_texel * block_cols))
        identity = self._shape[2:4] == self.btf.shape[2:4]       # full resolution: copies
        out = np.zeros((*self._shape[:2], wr.shape[0], wc.shape[0], 3),
                       np.float32 if identity else np.float64)
        for r0 in range(first_row, last_row, block_rows):
            r1 = min(r0 + block_rows, last_row)
            for c0 in range(first_col, last_col, block_cols):
                c1 = min(c0 + block_cols, last_col)
                part = self.part(slice(r0, r1), slice(c0, c1))
                if identity:
                    out[:, :, r0 - first_row:r1 - first_row, c0 - first_col:c1 - first_col] = part
                    continue
                out += np.einsum("ih,vlhwc,jw->vlijc", wr[:, r0:r1], part.astype(np.float64),
                                 wc[:, c0:c1], optimize=True)
        return out.astype(np.float32, copy=False)


    def _block_means(self, rows: slice, cols: slice, fy: int, fx: int) -> np.ndarray:
        """:meth:`read` where every target texel is the mean of fy x fx source texels: block
        means, a few target rows at a time (at most READ_BYTES of source each)."""
        nv, nl = self._shape[:2]
        width = cols.stop - cols.start
        per_row = self.btf.shape[0] * self.btf.shape[1] * 3 * 4 * fy * fx * width
        step = max(1, READ_BYTES // per_row)
        out = np.empty((nv, nl, rows.stop - rows.start, width, 3), np.float32)
        for r0 in range(rows.start, rows.stop, step):
            r1 = min(r0 + step, rows.stop)
            part = self.part(slice(r0 * fy, r1 * fy), slice(cols.start * fx, cols.stop * fx))
            blocks = part.reshape(nv, nl, r1 - r0, fy, width, fx, 3)
            out[:, :, r0 - rows.start:r1 - rows.start] = blocks.mean(axis=(3, 5),
                                                                     dtype=np.float64)
        return out


def area_filtered(btf: Btf, resolution: tuple[int, int], provenance: dict,
                  in_memory_bytes: int = 0) -> Btf:
    """``btf`` area-filtered to ``resolution`` (height, width), over the same directions,
    with ``provenance`` added to its own; read into memory at once when its float32 data
    take at most ``in_memory_bytes``, streamed from ``btf`` otherwise."""
    source = AreaFiltered(btf, resolution)
    nv, nl, height, width, _ = source.shape
    if nv * nl * height * width * 3 * 4 <= in_memory_bytes:
        source = ArraySource(source.read(slice(0, height), slice(0, width)))
    return Btf(source, btf.views, btf.lights, btf.value_scale,
               {**btf.provenance, **provenance})
