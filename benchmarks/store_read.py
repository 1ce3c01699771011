"""Reading a chunked store: tile by tile as the fitters read it (the default tiles, no
compute), for each codec and chunking a store could be written with, beside the limits
below it on this machine (a copy of a tile in memory on every core, and the chunk files'
bytes read from the page cache without decoding). Every read runs in a process of its own
that keeps freed memory for reuse, as the ``btfcl`` command does (the allocator setting is
process-wide).

    python -m benchmarks.store_read STORE.zarr       # the table for that store's data
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from zarr.codecs import BloscCodec

from btfcl.core.btf import Btf
from btfcl.io.store import CODEC, DEFAULT_CHUNK, read_store, write_store

# (what a reader sees in the table, the chunks' codec, chunk texels)
VARIANTS = [
    ("lz4, byte shuffle (the default)", CODEC, DEFAULT_CHUNK),
    ("lz4, no shuffle", BloscCodec(cname="lz4", clevel=5, shuffle="noshuffle"), DEFAULT_CHUNK),
    ("zstd level 1, byte shuffle", BloscCodec(cname="zstd", clevel=1, shuffle="shuffle"),
     DEFAULT_CHUNK),
    ("uncompressed (Blosc level 0)", BloscCodec(cname="lz4", clevel=0, shuffle="noshuffle"),
     DEFAULT_CHUNK),
    ("lz4, byte shuffle, 64² chunks", CODEC, (64, 64)),
]
READS = 2          # each rate is the best of this many reads, each in a fresh process


def _rate(store: str, mode: str) -> float:
    """GiB/s of float32 data: every default tile of ``store`` read (``mode`` "tiles") or
    the bytes of its chunk files read ("files"), in this process."""
    from btfcl.core.memory import reuse_freed_memory

    reuse_freed_memory()
    btf = read_store(store)
    start = time.perf_counter()
    if mode == "files":
        for path in sorted((Path(store) / "data" / "c").rglob("*")):
            if path.is_file():
                path.read_bytes()
    else:
        for tile in btf.tiles(btf.default_tile_shape()):
            del tile
    return btf.nbytes / 2**30 / (time.perf_counter() - start)


def read_rate(store: Path, mode: str = "tiles", reads: int = READS) -> float:
    """The best of ``reads`` :func:`_rate` measurements, each in a child process."""
    return max(float(subprocess.run([sys.executable, "-m", "benchmarks.store_read",
                                     str(store), mode], check=True, capture_output=True,
                                    text=True).stdout) for _ in range(reads))


def copy_rate(nbytes: int) -> float:
    """GiB/s of a copy of ``nbytes`` between two arrays already in memory, in slabs on
    every core (as the fitters copy tiles: :func:`btfcl.core.threads.assign`), best of 5."""
    from btfcl.core.threads import assign

    source = np.ones(nbytes // 4, np.float32)
    target = np.empty_like(source)
    best = np.inf
    for _ in range(5):
        start = time.perf_counter()
        assign(target, source)
        best = min(best, time.perf_counter() - start)
    return nbytes / 2**30 / best


def folder_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def section_lines(source: Btf, scratch: Path, reads: int = READS) -> list[str]:
    """Markdown lines: the read rate of ``source`` written with each of VARIANTS (into
    ``scratch``, one store at a time), the best of ``reads``, and the limits it is measured
    against."""
    tile_bytes = source.texel_bytes * int(np.prod(source.default_tile_shape()))
    lines = ["## Reading a chunked store", "",
             f"The stone of the table above ({source.nbytes / 2**30:.2f} GiB of float32) "
             "written with each codec and chunking (`write_store(..., codec=, chunk=)`), "
             "then read tile by tile as the fitters read it (the default tiles, no compute), "
             "each read in a process of its own that reuses freed memory as `btfcl` does, "
             f"best of {reads}. The limits below it, in the same run: the default store's "
             "chunk files read from the page cache without decoding (GiB/s of the float32 "
             f"data they hold), and a tile ({tile_bytes / 2**20:.0f} MiB) copied in memory on "
             "every core.", "",
             "| codec | chunk texels | GiB on disk | ratio | write s | read GiB/s |",
             "|---|---|---|---|---|---|"]
    for index, (name, codec, chunk) in enumerate(VARIANTS):
        store = scratch / f"variant{index}.zarr"
        start = time.perf_counter()
        write_store(source, store, chunk=chunk, codec=codec)
        seconds = time.perf_counter() - start
        disk = folder_bytes(store / "data")
        lines.append(f"| {name} | {chunk[0]}² | {disk / 2**30:.2f} | "
                     f"{source.nbytes / disk:.2f} | {seconds:.1f} | "
                     f"{read_rate(store, reads=reads):.2f} |")
        if index:                        # the default's, VARIANTS[0], is read once more
            shutil.rmtree(store)
    default_store = scratch / "variant0.zarr"
    files = read_rate(default_store, "files", reads)
    shutil.rmtree(default_store)
    return [*lines, f"| limit: the default's chunk files read, not decoded | "
            f"{DEFAULT_CHUNK[0]}² | | | | {files:.2f} |",
            f"| limit: a tile copied in memory | | | | | {copy_rate(tile_bytes):.2f} |", ""]


def main() -> None:
    if len(sys.argv) == 3:                                  # one measurement, in a child
        print(_rate(sys.argv[1], sys.argv[2]))
        return
    import tempfile

    with tempfile.TemporaryDirectory() as scratch:
        print("\n".join(section_lines(read_store(sys.argv[1]), Path(scratch))))


if __name__ == "__main__":
    main()
