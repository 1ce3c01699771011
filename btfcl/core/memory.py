"""Keeping freed memory for reuse in a process that streams large tiles (the ``btfcl``
command, a cluster worker). glibc's allocator serves every allocation above 32 MiB (a texel
tile, a decoded block) with fresh pages from the kernel and hands them back when freed; on
a virtual machine whose freed pages go back to the host, touching fresh pages ran at
0.06-0.2 GiB/s here against 3-7 GiB/s for reused ones, so reading a store tile took ten
times its decoding. :func:`reuse_freed_memory` makes glibc take large blocks from its heap
too and keep up to ``KEEP_BYTES`` of freed memory, so the next tile reuses the last one's
pages, and serves every thread from one arena. It changes the allocator of the whole
process, so the library never calls it on import; nothing happens where the C library is
not glibc. Within the library, a large temporary made for every tile is kept for the next
one (:class:`Scratch`). Once the tiles are done, :func:`release_kept_memory` gives the kept
memory back, so that the output is written into pages just freed."""

from __future__ import annotations

import ctypes
import ctypes.util
import threading
from functools import lru_cache

import numpy as np

M_TRIM_THRESHOLD, M_MMAP_MAX, M_ARENA_MAX = -1, -4, -8      # glibc's mallopt parameters
KEEP_BYTES = 2**30                         # freed memory kept at the top of the heap
ALIGNMENT = 64       # bytes; kernels read vectors through aligned pointer casts


@lru_cache(maxsize=1)
def _glibc() -> ctypes.CDLL | None:
    """The C library where it is glibc (it has ``mallopt`` and ``malloc_trim``), else None."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None
    return libc if hasattr(libc, "mallopt") and hasattr(libc, "malloc_trim") else None


def reuse_freed_memory() -> None:
    """Serve large allocations from the heap (no mmap), from one arena for every thread made
    from now on (glibc fixes the number of arenas when a thread first needs its own, so call
    it before starting threads), and keep freed memory up to ``KEEP_BYTES`` for reuse. One
    arena: another thread's arena grows in heaps of at most 64 MiB and unmaps a heap as soon
    as it is empty, whatever the trim threshold, so a read-ahead thread's tiles would come in
    fresh pages each time."""
    libc = _glibc()
    if libc is not None:
        libc.mallopt(M_ARENA_MAX, 1)
        libc.mallopt(M_MMAP_MAX, 0)
        libc.mallopt(M_TRIM_THRESHOLD, KEEP_BYTES)


def release_kept_memory() -> None:
    """Hand the freed memory that :func:`reuse_freed_memory` keeps back to the system
    (glibc's ``malloc_trim``), once a process has no more tiles to stream: the pages that
    come next, its output's arrays and the page cache its files are written through, are
    then pages it just freed, not fresh ones (docs/cluster.md gives what it saved on the
    development machine). Nothing happens where the C library is not glibc."""
    libc = _glibc()
    if libc is not None:
        libc.malloc_trim(0)


def aligned_empty(shape: tuple[int, ...], dtype: type[np.generic] = np.float32,
                  alignment: int = ALIGNMENT) -> np.ndarray:
    """An uninitialised array whose data starts on an ``alignment``-byte boundary (by default
    one an OpenCL buffer may use in place; a multiple of the item size)."""
    itemsize = np.dtype(dtype).itemsize
    count = int(np.prod(shape))
    raw = np.empty(count + alignment // itemsize, dtype=dtype)
    start = (-raw.ctypes.data % alignment) // itemsize
    return raw[start:start + count].reshape(shape)


def is_aligned(array: np.ndarray) -> bool:
    """Whether ``array`` is C-contiguous and starts on an ALIGNMENT-byte boundary (a kernel
    may read it in place)."""
    return array.flags.c_contiguous and array.ctypes.data % ALIGNMENT == 0


class Scratch:
    """Aligned arrays reused from call to call, one per name and thread: a temporary made for
    every tile (a planar copy) is written into the last one's pages, not fresh ones. An array
    stays valid until the same thread asks for the same name again."""

    def __init__(self):
        self._local = threading.local()

    def array(self, name: str, shape: tuple[int, ...],
              dtype: type[np.generic] = np.float32) -> np.ndarray:
        """The thread's array ``name`` of ``shape`` and ``dtype`` (contents undefined)."""
        arrays = self._local.__dict__.setdefault("arrays", {})
        array = arrays.get(name)
        if array is None or array.shape != tuple(shape) or array.dtype != dtype:
            arrays.pop(name, None)           # freed before its successor is made
            array = arrays[name] = aligned_empty(tuple(shape), dtype)
        return array
