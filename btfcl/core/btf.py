"""The BTF container: RGB values over (view, light, texel row, texel column).

A :class:`Btf` couples a *texel source* (an array in memory, a chunked on-disk store, or a
decoder that produces texel tiles on demand) with its view and light direction sets. Consumers
read it as a stream of texel tiles, so memory stays bounded by the tile size.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from btfcl.core.directions import DirectionSet
from btfcl.core.errors import ShapeError
from btfcl.core.threads import BackgroundThread

DEFAULT_TILE_BYTES = 128 * 2**20


@runtime_checkable
class TexelSource(Protocol):
    """Anything that returns BTF values for a rectangle of texels."""

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        """(V, L, H, W, 3)."""

    def read(self, rows: slice, cols: slice) -> np.ndarray:
        """float32 array of shape (V, L, rows, cols, 3) for the texel rectangle."""


class ArraySource:
    """A texel source over an array with numpy slicing: ndarray, memmap or zarr array.

    Parameters
    ----------
    array : array-like of shape (V, L, H, W, 3)
        Linear RGB values.
    chunks : tuple of int, optional
        (rows, cols) of the array's storage chunks; tiles are aligned to them.
    """

    def __init__(self, array, chunks: tuple[int, int] | None = None):
        shape = tuple(int(n) for n in array.shape)
        if len(shape) != 5 or shape[4] != 3:
            raise ShapeError(f"BTF data must have shape (V, L, H, W, 3), got {shape}")
        if min(shape) == 0:
            raise ShapeError(f"BTF data has an empty axis: shape {shape}")
        self.array = array
        self.chunks = chunks
        self._shape = shape

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        return self._shape

    def read(self, rows: slice, cols: slice) -> np.ndarray:
        """A copy, so that callers may modify tiles without touching the source."""
        return np.array(self.array[:, :, rows, cols, :], dtype=np.float32, copy=True)


@dataclass(frozen=True)
class Tile:
    """A rectangle of texels with all their view and light samples.

    ``data`` has shape (V, L, h, w, 3); its top-left texel is (``row0``, ``col0``).
    """

    row0: int
    col0: int
    data: np.ndarray

    @property
    def rows(self) -> slice:
        return slice(self.row0, self.row0 + self.data.shape[2])

    @property
    def cols(self) -> slice:
        return slice(self.col0, self.col0 + self.data.shape[3])


@dataclass
class Btf:
    """A bidirectional texture function with its direction sets.

    Parameters
    ----------
    source : TexelSource
        Values of shape (V, L, H, W, 3): linear RGB, cosine (n . l) included.
    views, lights : DirectionSet
        The V measured view and L measured light directions.
    value_scale : float
        Factor from the stored values to the source's own units (1 for data stored as read).
    provenance : dict
        Where the data came from: format, path, reader options, notes.
    """

    source: TexelSource
    views: DirectionSet
    lights: DirectionSet
    value_scale: float = 1.0
    provenance: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        shape = self.source.shape
        if len(shape) != 5 or shape[4] != 3:
            raise ShapeError(f"BTF data must have shape (V, L, H, W, 3), got {shape}")
        if shape[:2] != (len(self.views), len(self.lights)):
            raise ShapeError(
                f"data has {shape[0]} views x {shape[1]} lights but the direction sets have "
                f"{len(self.views)} views and {len(self.lights)} lights"
            )

    @classmethod
    def from_array(cls, data, views: DirectionSet, lights: DirectionSet, **kwargs) -> Btf:
        """A BTF held in memory; ``data`` is converted to float32 of shape (V, L, H, W, 3)."""
        return cls(ArraySource(np.asarray(data, dtype=np.float32)), views, lights, **kwargs)

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        return self.source.shape

    @property
    def height(self) -> int:
        return self.shape[2]

    @property
    def width(self) -> int:
        return self.shape[3]

    @property
    def nbytes(self) -> int:
        """Size of the whole BTF as float32."""
        return int(np.prod(self.shape)) * 4

    @property
    def texel_bytes(self) -> int:
        """Bytes of one texel's samples (all view and light pairs, RGB) as float32."""
        return self.shape[0] * self.shape[1] * 3 * 4

    def read(self, rows: slice, cols: slice) -> np.ndarray:
        """Values of a texel rectangle, float32 array of shape (V, L, h, w, 3)."""
        data = self.source.read(rows, cols)
        expected = (*self.shape[:2], _span(rows, self.height), _span(cols, self.width), 3)
        if data.shape != expected:
            raise ShapeError(f"texel source returned {data.shape}, expected {expected}")
        return data

    def default_tile_shape(self, budget_bytes: int = DEFAULT_TILE_BYTES) -> tuple[int, int]:
        """(rows, cols) of tiles that fit ``budget_bytes`` as float32, aligned to chunks."""
        texels = max(1, budget_bytes // self.texel_bytes)
        chunks = getattr(self.source, "chunks", None)
        if chunks:
            chunk_rows, chunk_cols = chunks
            blocks = max(1, texels // (chunk_rows * chunk_cols))
            across = max(1, min(blocks, -(-self.width // chunk_cols)))
            down = max(1, blocks // across)
            return min(self.height, down * chunk_rows), min(self.width, across * chunk_cols)
        if texels >= self.width:
            return min(self.height, texels // self.width), self.width
        return 1, texels

    def tile_grid(self, tile_shape: tuple[int, int] | None = None) -> list[tuple[slice, slice]]:
        """Row-major list of (rows, cols) slices covering every texel once."""
        tile_rows, tile_cols = tile_shape or self.default_tile_shape()
        if tile_rows < 1 or tile_cols < 1:
            raise ShapeError(f"tile shape must be positive, got {tile_shape}")
        return [
            (slice(r, min(r + tile_rows, self.height)), slice(c, min(c + tile_cols, self.width)))
            for r in range(0, self.height, tile_rows)
            for c in range(0, self.width, tile_cols)
        ]

    def tiles(self, tile_shape: tuple[int, int] | None = None, prefetch: bool = False,
              grid: list[tuple[slice, slice]] | None = None) -> Iterator[Tile]:
        """Stream the BTF as texel tiles of at most ``tile_shape`` (rows, cols), or the tiles
        of ``grid`` (a part of a :meth:`tile_grid`).

        With ``prefetch``, the next tile is read in a background thread while the caller
        works on the current one (decoders and decompressors release the GIL); two tiles are
        then in memory at once.
        """
        grid = self.tile_grid(tile_shape) if grid is None else grid
        if not prefetch:
            for rows, cols in grid:
                yield Tile(rows.start, cols.start, self.read(rows, cols))
            return
        with BackgroundThread("btfcl tile reader") as reader:
            pending = reader.submit(self.read, *grid[0]) if grid else None
            for index, (rows, cols) in enumerate(grid):
                data = pending.result()
                if index + 1 < len(grid):
                    pending = reader.submit(self.read, *grid[index + 1])
                yield Tile(rows.start, cols.start, data)

    def image(self, view: int, light: int,
              tile_shape: tuple[int, int] | None = None) -> np.ndarray:
        """The texture seen from one view under one light, float32 of shape (H, W, 3)."""
        if not (0 <= view < self.shape[0] and 0 <= light < self.shape[1]):
            raise ShapeError(f"view {view} / light {light} out of range: the BTF has "
                             f"{self.shape[0]} views and {self.shape[1]} lights")
        out = np.empty((self.height, self.width, 3), dtype=np.float32)
        for tile in self.tiles(tile_shape):
            out[tile.rows, tile.cols] = tile.data[view, light]
        return out

    def to_array(self) -> np.ndarray:
        """All values in memory, float32 array of shape (V, L, H, W, 3)."""
        return self.read(slice(0, self.height), slice(0, self.width))

    def load(self) -> Btf:
        """The same BTF with its values held in memory."""
        return Btf.from_array(
            self.to_array(), self.views, self.lights,
            value_scale=self.value_scale, provenance=dict(self.provenance),
        )


def _span(index: slice, size: int) -> int:
    start, stop, step = index.indices(size)
    if step != 1:
        raise ShapeError("texel slices must have step 1")
    return max(0, stop - start)
