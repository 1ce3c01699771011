"""Python values kept in files written past the page cache (``O_DIRECT`` where the system and
the file system allow it, plain writes elsewhere), for data written once and read back
rarely, such as a checkpoint's finished tiles. A buffered write fills the page cache with
fresh pages; on a virtual machine whose free memory goes back to the host, each such page
is a fault the host serves (docs/cluster.md gives the cost measured on the development
machine).

A file holds a value pickled with protocol 5, its arrays' memory out of band: a header
(magic, segment count, segment sizes), then the pickle stream and each array's bytes, every
segment starting on a ``BLOCK`` boundary, as direct I/O requires. The segments go through
one page-aligned staging buffer, reused by every write (one at a time), so the arrays
themselves need no alignment."""

from __future__ import annotations

import errno
import io
import mmap
import os
import pickle
import struct
import threading
from collections.abc import Iterator
from contextlib import closing
from pathlib import Path

import numpy as np

from btfcl.core.errors import FormatError
from btfcl.core.memory import aligned_empty

MAGIC = b"BTFCLDF1"
BLOCK = 4096                 # bytes; direct I/O's alignment of offsets, sizes and memory
STAGING_BYTES = 8 * 2**20    # the staging buffer, a multiple of BLOCK
MAX_SEGMENTS = 2**20         # the most a file holds; more in a header means it is damaged
_BINARY = getattr(os, "O_BINARY", 0)    # Windows: no newline translation
_staging: list[mmap.mmap] = []
_staging_lock = threading.Lock()


def _padded(size: int) -> int:
    return -(-size // BLOCK) * BLOCK


def _staging_buffer() -> mmap.mmap:
    """The page-aligned staging buffer (hold ``_staging_lock``), made once per process."""
    if not _staging:
        _staging.append(mmap.mmap(-1, STAGING_BYTES))
    return _staging[0]


def _segments(value) -> list[memoryview]:
    """The pickle stream of ``value`` and the raw bytes of its out-of-band buffers."""
    buffers: list[pickle.PickleBuffer] = []
    stream = pickle.dumps(value, protocol=5, buffer_callback=buffers.append)
    return [memoryview(stream), *(buffer.raw() for buffer in buffers)]


def _write_blocks(fd: int, header: bytes, segments: list[memoryview]) -> None:
    """Write the header and segments, each padded to BLOCK, through the staging buffer."""
    staging = _staging_buffer()
    view = memoryview(staging)
    filled = 0

    def flush(size: int) -> None:
        written = 0
        while written < size:
            written += os.write(fd, view[written:size])

    zeros = memoryview(bytes(BLOCK))          # each segment padded to a block boundary
    for segment in [memoryview(header), *segments]:
        for piece in (segment, zeros[:_padded(segment.nbytes) - segment.nbytes]):
            offset = 0
            while offset < piece.nbytes:
                count = min(piece.nbytes - offset, STAGING_BYTES - filled)
                view[filled:filled + count] = piece[offset:offset + count]
                filled += count
                offset += count
                if filled == STAGING_BYTES:
                    flush(filled)
                    filled = 0
    flush(filled)


def _attempts(path: Path, flags: int) -> Iterator[tuple[int, bool]]:
    """(descriptor, direct) of ``path``: opened with ``O_DIRECT``, then, if the caller asks for
    another (the file system refused direct I/O), a plain one; each is closed after use (the
    caller closes the generator)."""
    direct = getattr(os, "O_DIRECT", 0)
    for extra in ([direct, 0] if direct else [0]):
        try:
            fd = os.open(path, flags | extra | _BINARY, 0o644)
        except OSError as error:
            if extra and error.errno == errno.EINVAL:     # e.g. tmpfs: no direct I/O
                continue
            raise
        try:
            yield fd, bool(extra)
        finally:
            os.close(fd)


def dump(value, path: Path) -> None:
    """Write ``value`` to ``path`` (replacing it), past the page cache where possible."""
    segments = _segments(value)
    if len(segments) > MAX_SEGMENTS:
        raise ValueError(f"{path}: {len(segments) - 1} arrays exceed a file's "
                         f"{MAX_SEGMENTS - 1}")
    header = MAGIC + struct.pack(f"<Q{len(segments)}Q", len(segments),
                                 *(segment.nbytes for segment in segments))
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC
    with _staging_lock, closing(_attempts(path, flags)) as attempts:
        for fd, direct in attempts:
            try:
                _write_blocks(fd, header, segments)
                return
            except OSError as error:
                if not (direct and error.errno == errno.EINVAL):
                    raise


def _read_at(file: io.FileIO, offset: int, size: int) -> np.ndarray:
    """Up to ``size`` bytes at ``offset`` (a multiple of BLOCK) of ``file``: fewer at its end."""
    buffer = aligned_empty((_padded(size),), np.uint8, BLOCK)    # a direct read's target
    file.seek(offset)
    got = 0
    while got < size and (count := file.readinto(memoryview(buffer)[got:])):
        got += count
    return buffer[:min(got, size)]


def _read_segments(file: io.FileIO, path: Path) -> list[np.ndarray]:
    """The segments of the file :func:`dump` wrote, the pickle stream first."""
    length = os.fstat(file.fileno()).st_size
    first = _read_at(file, 0, BLOCK)
    if first[:len(MAGIC)].tobytes() != MAGIC or first.size < len(MAGIC) + 8:
        raise FormatError(f"{path}: not a btfcl direct file")
    (count,) = struct.unpack("<Q", first[len(MAGIC):len(MAGIC) + 8].tobytes())
    header_size = len(MAGIC) + 8 + 8 * count
    if not 1 <= count <= MAX_SEGMENTS or header_size > length:
        raise FormatError(f"{path}: damaged header")
    header = first if header_size <= first.size else _read_at(file, 0, header_size)
    sizes = struct.unpack(f"<{count}Q", header[len(MAGIC) + 8:header_size].tobytes())
    if _padded(header_size) + sum(_padded(size) for size in sizes) > length:
        raise FormatError(f"{path}: truncated")
    segments, offset = [], _padded(header_size)
    for size in sizes:
        segment = _read_at(file, offset, size) if size else np.empty(0, np.uint8)
        if segment.size < size:
            raise FormatError(f"{path}: truncated")
        segments.append(segment)
        offset += _padded(size)
    return segments


def load(path: Path):
    """The value :func:`dump` wrote to ``path``, read past the page cache where possible; a
    FormatError names a damaged file."""
    with closing(_attempts(path, os.O_RDONLY)) as attempts:
        for fd, direct in attempts:
            try:
                segments = _read_segments(io.FileIO(fd, closefd=False), path)
                break
            except OSError as error:
                if not (direct and error.errno == errno.EINVAL):
                    raise
    try:
        return pickle.loads(segments[0].tobytes(), buffers=segments[1:])
    except Exception as error:     # a damaged stream fails in many ways: name the file
        raise FormatError(f"{path}: damaged contents ({type(error).__name__})") from None
