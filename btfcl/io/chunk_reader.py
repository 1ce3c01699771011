"""Reading a local store's tiles straight from its chunk files: zarr 3's asynchronous reads
cost about a millisecond per chunk here, thirty times Blosc's own decoding of one, and a
texel tile is hundreds of chunks (one per view and chunk of texels). :class:`ChunkReader`
opens the chunk files of a tile, decodes them with Blosc in a thread pool (the codec
releases the GIL) and copies each into its place. Only the layout btfcl writes takes this
path: a local zarr v3 array of float32 with a regular chunk grid, default "/" chunk keys,
NaN as fill value, and the codecs bytes (little endian) then Blosc; :func:`chunk_reader`
returns None otherwise and the store reads through zarr. A missing chunk file raises
:class:`MissingChunk` in a store that wrote every chunk, and reads as NaN (the fill value)
in another."""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from numcodecs import Blosc

from btfcl.core.memory import aligned_empty
from btfcl.core.threads import usable_cores

READ_THREADS = usable_cores()


class MissingChunk(Exception):
    """A chunk file of a tile is missing; ``key`` is its key within the array."""

    def __init__(self, key: str):
        super().__init__(key)
        self.key = key


class ChunkReader:
    """Tiles of a local zarr v3 array of shape (V, L, H, W, 3) from its chunk files under
    ``folder``, chunked (1, L, rows, cols, 3); with ``complete`` (every chunk written) a
    missing chunk file is an error, else NaN."""

    def __init__(self, folder: Path, shape: tuple[int, ...], chunk_shape: tuple[int, ...],
                 complete: bool):
        self.folder, self.shape, self.chunk_shape = folder, shape, chunk_shape
        self.complete = complete
        self.codec = Blosc()         # decoding reads the compressor and shuffle from the data
        self._start()

    def _start(self) -> None:
        """The thread pool and per-thread buffers, of this process (a forked child makes
        its own: the parent's threads do not exist there)."""
        self.pool = ThreadPoolExecutor(max_workers=READ_THREADS)
        self._local = threading.local()
        self._pid = os.getpid()

    def _chunk(self, out: np.ndarray, view: int, row: int, col: int, rows: slice,
               cols: slice) -> None:
        """Decode chunk (view, row, col) and copy its part inside (rows, cols) into ``out``
        (V, L, h, w, 3), whose first texel is (rows.start, cols.start)."""
        _, nl, cr, cc, _ = self.chunk_shape
        r0, c0 = row * cr, col * cc
        r1, c1 = min(r0 + cr, self.shape[2]), min(c0 + cc, self.shape[3])
        lo_r, hi_r = max(r0, rows.start), min(r1, rows.stop)
        lo_c, hi_c = max(c0, cols.start), min(c1, cols.stop)
        target = out[view, :, lo_r - rows.start:hi_r - rows.start,
                     lo_c - cols.start:hi_c - cols.start]
        key = f"c/{view}/0/{row}/{col}/0"
        path = self.folder / key
        try:
            encoded = path.read_bytes()
        except FileNotFoundError:
            if self.complete:
                raise MissingChunk(key) from None
            target[...] = np.nan
            return
        # a chunk is stored whole, edge chunks included (zarr pads them to the chunk shape);
        # Blosc decodes a smaller frame without a word: its 16-byte header holds the
        # uncompressed size at bytes 4-7 (little endian, the Blosc 1 format)
        size = int.from_bytes(encoded[4:8], "little") if len(encoded) >= 16 else -1
        expected = nl * cr * cc * 3 * 4
        if size != expected:
            raise ValueError(f"chunk {path} decodes to {size} bytes, not {expected}")
        if target.shape == (nl, cr, cc, 3) and target.flags.c_contiguous:
            self.codec.decode(encoded, out=target)      # a tile of whole chunks: in place
            return
        # otherwise each thread decodes into a buffer of its own, reused: fresh pages cost
        # more than the decoding on some machines
        buffer = getattr(self._local, "buffer", None)
        if buffer is None:
            buffer = self._local.buffer = np.empty((nl, cr, cc, 3), "<f4")
        self.codec.decode(encoded, out=buffer)
        target[...] = buffer[:, lo_r - r0:hi_r - r0, lo_c - c0:hi_c - c0]

    def read(self, rows: slice, cols: slice) -> np.ndarray:
        """float32 (V, L, rows, cols, 3) for slices of step 1 within the array (as
        ``slice.indices`` gives them)."""
        if os.getpid() != self._pid:
            self._start()
        nv, nl = self.shape[:2]
        cr, cc = self.chunk_shape[2:4]
        # aligned: the Gram pass's products then read the tile in place
        out = aligned_empty((nv, nl, rows.stop - rows.start, cols.stop - cols.start, 3))
        jobs = [self.pool.submit(self._chunk, out, v, i, j, rows, cols)
                for v in range(nv)
                for i in range(rows.start // cr, (rows.stop - 1) // cr + 1)
                for j in range(cols.start // cc, (cols.stop - 1) // cc + 1)]
        for job in jobs:
            job.result()
        return out


def chunk_reader(array, complete: bool) -> ChunkReader | None:
    """A :class:`ChunkReader` for the zarr array ``array`` (``complete``: every chunk is
    written), or None where its layout is not the one btfcl writes to a local folder."""
    from zarr.codecs import BloscCodec, BytesCodec
    from zarr.storage import LocalStore

    metadata = getattr(array, "metadata", None)
    if not isinstance(array.store, LocalStore) or getattr(metadata, "zarr_format", 0) != 3:
        return None
    codecs = tuple(metadata.codecs)
    grid = getattr(metadata.chunk_grid, "chunk_shape", None)
    separator = getattr(metadata.chunk_key_encoding, "separator", None)
    layout_ok = (len(codecs) == 2 and isinstance(codecs[0], BytesCodec)
                 and str(getattr(codecs[0].endian, "value", codecs[0].endian)) == "little"
                 and isinstance(codecs[1], BloscCodec) and grid is not None
                 and type(metadata.chunk_key_encoding).__name__ == "DefaultChunkKeyEncoding"
                 and separator == "/" and np.dtype(array.dtype) == np.dtype("<f4")
                 and len(grid) == 5 and grid[0] == 1 and grid[1] == array.shape[1]
                 and grid[4] == 3 and np.isnan(float(metadata.fill_value)))
    if not layout_ok:
        return None
    return ChunkReader(Path(array.store.root) / array.path, tuple(array.shape), tuple(grid),
                       complete)
