"""The chunked on-disk store: a zarr v3 group holding one BTF larger than memory.

Layout: array ``data`` of shape (V, L, H, W, 3), chunked (1, L, tile rows, tile cols, 3) so a
texel tile reads V chunks and a view is written once per chunk, compressed with Blosc/LZ4 and
byte shuffling (faster to read than zarr's default zstd at a similar ratio on BTF data);
group attributes hold the direction sets (with their triangulations), ``value_scale`` and
``provenance``. Every chunk is written, those whose samples are all NaN too, and the attribute
``every_chunk_written`` says so: in such a store a missing chunk is an error (an interrupted or
damaged store), told from NaN data, which the fits refuse or mask (``--mask-nonfinite``) as
they do any source's. In a store without it (an older btfcl's, another tool's) a missing
chunk is NaN, zarr's fill value, as zarr itself reads it.
"""

from __future__ import annotations

import asyncio
import itertools
import sys
import urllib.parse
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from btfcl.core.atomic import Accepts, atomic_output, read_json_object, register_folder_kind
from btfcl.core.btf import ArraySource, Btf
from btfcl.core.directions import DirectionSet
from btfcl.core.errors import BtfclError, FormatError
from btfcl.core.precision import data_values
from btfcl.io.chunk_reader import MissingChunk, chunk_reader

STORE_FORMAT = "btfcl-store"
STORE_VERSION = 1
DEFAULT_CHUNK = (32, 32)
DIMENSIONS = 5       # of the array "data": (V, L, H, W, 3)
CODEC = BloscCodec(cname="lz4", clevel=5, shuffle="shuffle")
WRITE_EVERY_CHUNK = {"write_empty_chunks": True}   # zarr skips chunks of fill values otherwise
COMPLETE = "every_chunk_written"    # the attribute of a store that wrote every chunk


@register_folder_kind
def _store_folder(path: Path) -> Accepts | None:
    """What a store holds: the group's ``zarr.json``, the array ``data`` (``data/zarr.json``)
    and its chunks ``data/c/I/J/K/L/M``, with the folders on the way."""
    attributes = (read_json_object(path / "zarr.json") or {}).get("attributes")
    if not isinstance(attributes, dict) or attributes.get("format") != STORE_FORMAT:
        return None

    def accepts(parts: tuple[str, ...], is_dir: bool) -> bool:
        if parts in (("zarr.json",), ("data", "zarr.json")):
            return not is_dir
        if parts in (("data",), ("data", "c")):
            return is_dir
        indices = parts[2:]
        if parts[:2] != ("data", "c") or not all(i.isdigit() for i in indices):
            return False
        return len(indices) < DIMENSIONS if is_dir else len(indices) == DIMENSIONS

    return accepts


def is_store(path: Path) -> bool:
    """True for a folder that is a zarr group (``zarr.json`` present)."""
    return path.is_dir() and (path / "zarr.json").is_file()


def missing_chunk(path: Path | str, chunk: str, rows: slice, cols: slice) -> FormatError:
    """The error of a tile of texels (rows, cols) of the store at ``path`` whose chunk
    ``chunk`` (its key in the array ``data``) is missing."""
    return FormatError(f"{path}: texels rows {rows.start}..{rows.stop - 1}, cols {cols.start}.."
                       f"{cols.stop - 1}: chunk data/{chunk} is missing (an interrupted or "
                       "damaged store)")


class StoreSource(ArraySource):
    """Tiles of a store's ``data`` array; damaged chunks are format errors, and so are
    missing ones where the store wrote every chunk (``complete``)."""

    def __init__(self, array, chunks: tuple[int, int], path: Path | str, complete: bool):
        super().__init__(array, chunks)
        self.path, self.complete = path, complete
        self.reader = chunk_reader(array, complete)      # local stores: chunk files directly

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["reader"] = None                 # a thread pool: rebuilt where unpickled
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.reader = chunk_reader(self.array, self.complete)

    def read(self, rows: slice, cols: slice) -> np.ndarray:
        rows = slice(*rows.indices(self.shape[2]))
        cols = slice(*cols.indices(self.shape[3]))
        direct = self.reader is not None and rows.step == cols.step == 1 \
            and rows.stop > rows.start and cols.stop > cols.start
        try:
            tile = self.reader.read(rows, cols) if direct else super().read(rows, cols)
        except MissingChunk as missing:
            raise missing_chunk(self.path, missing.key, rows, cols) from None
        except Exception as error:  # codecs raise RuntimeError, ValueError, ...
            raise FormatError(f"{self.path}: cannot read texels rows {rows.start}.."
                              f"{rows.stop - 1}, cols {cols.start}..{cols.stop - 1} "
                              f"({type(error).__name__}: {error})") from None
        if self.complete and not direct and np.isnan(tile).any():   # zarr fills missing chunks
            self._check_chunks(rows, cols)
        return tile

    def _check_chunks(self, rows: slice, cols: slice) -> None:
        """FormatError if a chunk of texels (rows, cols) is missing from the store."""
        from zarr.core.sync import sync

        spans = [(0, n) for n in self.array.shape]
        spans[2:4] = [(rows.start, rows.stop), (cols.start, cols.stop)]
        indices = [range(start // size, (stop - 1) // size + 1)
                   for (start, stop), size in zip(spans, self.array.chunks, strict=True)]
        prefix = f"{self.array.path}/" if self.array.path else ""
        keys = [self.array.metadata.encode_chunk_key(c) for c in itertools.product(*indices)]

        async def exist() -> list[bool]:       # concurrently: one round trip each on a URL
            return await asyncio.gather(*(self.array.store.exists(prefix + k) for k in keys))

        for key, present in zip(keys, sync(exist()), strict=True):
            if not present:
                raise missing_chunk(self.path, key, rows, cols)


def is_url(location: str | Path) -> bool:
    """Whether ``location`` is a URL (``s3://bucket/stone.zarr``, ``file:///...``) rather
    than a path."""
    return "://" in str(location)


def local_paths(locations: Iterable[str | Path]) -> list[Path]:
    """The paths of the local ``locations``: the paths, and the paths of ``file://`` URLs;
    URLs of other schemes are left out."""
    paths = []
    for location in locations:
        parsed = urllib.parse.urlparse(str(location)) if is_url(location) else None
        if parsed is None:
            paths.append(Path(location))
        elif parsed.scheme == "file":
            paths.append(Path(urllib.parse.unquote(parsed.path)))
    return paths


def read_store(path: str | Path) -> Btf:
    """Open a chunked store lazily, at a path or at a URL fsspec reads (``s3://``,
    ``gs://``, ``file://``, ...); tiles are read when requested."""
    path = str(path) if is_url(path) else Path(path)
    try:
        group = zarr.open_group(str(path), mode="r")
        attrs = dict(group.attrs)
        data = group["data"]
    except (BtfclError, KeyError) as error:
        raise FormatError(f"{path}: not a btfcl store (missing {error})") from None
    except Exception as error:  # zarr raises a variety of errors for damaged stores
        raise FormatError(f"{path}: not a readable zarr store ({error})") from None
    if attrs.get("format") != STORE_FORMAT:
        raise FormatError(f"{path}: attribute 'format' is {attrs.get('format')!r}, expected "
                          f"{STORE_FORMAT!r}")
    if attrs.get("version") != STORE_VERSION:
        raise FormatError(f"{path}: store version {attrs.get('version')!r} is not supported "
                          f"(this btfcl reads version {STORE_VERSION})")
    try:
        views = DirectionSet.from_dict(attrs["views"])
        lights = DirectionSet.from_dict(attrs["lights"])
    except (KeyError, TypeError, ValueError, BtfclError) as error:
        raise FormatError(f"{path}: bad direction sets in the store attributes ({error})") from None
    if data.ndim != 5 or data.shape[:2] != (len(views), len(lights)) or data.shape[4] != 3:
        raise FormatError(f"{path}: 'data' has shape {data.shape}, expected "
                          f"({len(views)}, {len(lights)}, H, W, 3)")
    chunks = (int(data.chunks[2]), int(data.chunks[3]))
    return Btf(StoreSource(data, chunks, path, bool(attrs.get(COMPLETE))), views, lights,
               value_scale=float(attrs.get("value_scale", 1.0)),
               provenance={**attrs.get("provenance", {}), "format": "store", "path": str(path)})


class StoreWriter:
    """Create a store and fill it by views or by texel tiles; it appears only on success.

    Use as a context manager; :meth:`btf` gives the finished store after the block. Inside
    it, ``temporary`` is where the store is being written: other processes may fill distinct
    chunks there (a view each, or chunk-aligned tiles) through :func:`open_for_writing`.
    """

    def __init__(self, path: str | Path, shape: tuple[int, int, int, int, int],
                 views: DirectionSet, lights: DirectionSet, value_scale: float = 1.0,
                 provenance: dict | None = None, chunk: tuple[int, int] = DEFAULT_CHUNK,
                 dtype: str = "float32", codec: BloscCodec = CODEC):
        if dtype not in ("float32", "float16"):
            raise FormatError(f"store dtype must be float32 or float16, got {dtype!r}")
        self.path = Path(path)
        self.shape = tuple(int(n) for n in shape)
        self._chunk = (1, self.shape[1], min(chunk[0], self.shape[2]),
                       min(chunk[1], self.shape[3]), 3)
        self._attrs = {
            "format": STORE_FORMAT, "version": STORE_VERSION,
            "views": views.to_dict(), "lights": lights.to_dict(),
            "value_scale": float(value_scale), "provenance": dict(provenance or {}),
            COMPLETE: True,
        }
        self._dtype, self._codec = dtype, codec
        self._atomic = atomic_output(self.path, directory=True)
        self.data = None

    def __enter__(self) -> StoreWriter:
        temporary = self.temporary = self._atomic.__enter__()
        try:
            group = zarr.open_group(str(temporary), mode="w")
            group.attrs.update(self._attrs)
            self.data = group.create_array("data", shape=self.shape, chunks=self._chunk,
                                           dtype=self._dtype, fill_value=np.nan,
                                           compressors=self._codec, config=WRITE_EVERY_CHUNK)
        except BaseException:
            # the atomic write removes the temporary and reports the failure as its own
            if not self._atomic.__exit__(*sys.exc_info()):
                raise
        return self

    def __exit__(self, *exc) -> None:
        self._atomic.__exit__(*exc)

    def write_view(self, view: int, slab: np.ndarray) -> None:
        """Store all lights of one view: ``slab`` of shape (L, H, W, 3)."""
        self.data[view] = data_values(slab, self._dtype == "float16", f"{self.path} view {view}")

    def write_tile(self, rows: slice, cols: slice, tile: np.ndarray) -> None:
        """Store all samples of a texel rectangle: ``tile`` of shape (V, L, h, w, 3)."""
        where = f"{self.path} texels rows {rows.start}..{rows.stop - 1}, cols {cols.start}.."
        self.data[:, :, rows, cols, :] = data_values(tile, self._dtype == "float16",
                                                     f"{where}{cols.stop - 1}")

    @property
    def tile_shape(self) -> tuple[int, int]:
        """Texel (rows, cols) of one chunk."""
        return self._chunk[2], self._chunk[3]

    def btf(self) -> Btf:
        """The finished store, opened for reading."""
        return read_store(self.path)


def open_for_writing(temporary: str | Path):
    """The ``data`` array of a store a :class:`StoreWriter` is writing, for another process
    to fill some of its chunks."""
    return zarr.open_group(str(temporary), mode="r+")["data"].with_config(WRITE_EVERY_CHUNK)


def write_store(btf: Btf, path: str | Path, chunk: tuple[int, int] = DEFAULT_CHUNK,
                dtype: str = "float32", codec: BloscCodec = CODEC) -> None:
    """Copy any BTF into a chunked store, tile by tile (memory bounded by the tile size);
    ``codec``: the chunks' Blosc compression (the default's choice: docs/benchmarks.md,
    "Reading a chunked store")."""
    with StoreWriter(path, btf.shape, btf.views, btf.lights, btf.value_scale,
                     btf.provenance, chunk, dtype, codec) as writer:
        rows, cols = btf.default_tile_shape()
        chunk_rows, chunk_cols = writer.tile_shape
        aligned = (max(chunk_rows, rows // chunk_rows * chunk_rows),
                   max(chunk_cols, cols // chunk_cols * chunk_cols))
        for tile in btf.tiles(aligned):
            writer.write_tile(tile.rows, tile.cols, tile.data)
