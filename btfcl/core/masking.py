"""Data with NaN or infinite samples: which samples are masked, and BTFs with them filled
(``btfcl fit --mask-nonfinite``, fitted by :mod:`btfcl.models.masked`).

A sample (view, light, texel) whose RGB is not all finite is masked. The fit then runs on
filled data: first each masked sample takes the mean of its texel's finite samples in the
same view (over all views where that view has none; 0 for a texel without any), then, for
``passes - 1`` more fits, the previous fit's own value at that sample. This is the EM
algorithm for least squares with missing values: at its fixed point a masked sample has no
residual and so no pull on the fit, and each pass brings the fit closer to the one that
ignores the masked samples. The reported eps, RMSE and PSNR use the finite samples only
(``btfcl.core.metrics.evaluate(..., masked=True)``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from btfcl.core.btf import Btf


def finite_samples(tile: np.ndarray) -> np.ndarray:
    """Boolean (V, L, h, w): the samples of a tile (V, L, h, w, 3) whose RGB is finite."""
    return np.isfinite(tile).all(axis=-1)


def mean_fill(rows: slice, cols: slice, tile: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Values for the masked samples of ``tile``: per texel the mean of its finite samples in
    the same view, else over all its finite samples, else 0. Shape of ``tile``."""
    clean = np.where(valid[..., None], tile, 0.0).astype(np.float64)
    count_view = valid.sum(axis=1, keepdims=True)[..., None]             # (V, 1, h, w, 1)
    per_view = clean.sum(axis=1, keepdims=True) / np.maximum(count_view, 1)
    count_all = valid.sum(axis=(0, 1), keepdims=True)[..., None]
    overall = clean.sum(axis=(0, 1), keepdims=True) / np.maximum(count_all, 1)
    fill = np.where(count_view > 0, per_view, overall)
    return np.broadcast_to(fill, tile.shape)


class ModelFill:
    """Values for masked samples from a fitted model: its value at the same sample."""

    def __init__(self, model):
        self.model = model

    def __call__(self, rows: slice, cols: slice, tile: np.ndarray,
                 valid: np.ndarray) -> np.ndarray:
        return self.model.measured(rows, cols)


class FilledSource:
    """Texel source of a BTF with its masked samples replaced by ``fill(rows, cols, tile,
    valid)`` (an array of the tile's shape)."""

    def __init__(self, btf: Btf, fill: Callable[..., np.ndarray]):
        self.btf, self.fill = btf, fill
        self.chunks = getattr(btf.source, "chunks", None)

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        return self.btf.shape

    def read(self, rows: slice, cols: slice) -> np.ndarray:
        tile = self.btf.read(rows, cols)
        valid = finite_samples(tile)
        if valid.all():
            return tile
        fill = self.fill(rows, cols, tile, valid)
        return np.where(valid[..., None], tile, fill).astype(np.float32)


@dataclass
class MaskCount:
    """Masked samples and the texels that have any, over a whole BTF."""

    samples: int
    texels: int


def count_masked(btf: Btf, tile_shape: tuple[int, int] | None = None) -> MaskCount:
    """Scan the BTF once for non-finite samples."""
    samples = texels = 0
    for tile in btf.tiles(tile_shape, prefetch=True):
        masked = ~finite_samples(tile.data)
        samples += int(masked.sum())
        texels += int(masked.any(axis=(0, 1)).sum())
    return MaskCount(samples, texels)


def filled(btf: Btf, fill: Callable[..., np.ndarray]) -> Btf:
    """``btf`` with its masked samples replaced by ``fill`` (see :class:`FilledSource`)."""
    return Btf(FilledSource(btf, fill), btf.views, btf.lights, btf.value_scale,
               dict(btf.provenance))
