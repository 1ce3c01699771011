"""Store read throughput: a chunked store read tile by tile (the fitters' default tiles,
no compute), through btfcl's chunk-file reader and through zarr, each with and without
reuse of freed memory; every run in a process of its own, since the allocator setting is
process-wide.

    python -m benchmarks.store_read STORE.zarr
"""

from __future__ import annotations

import subprocess
import sys
import time


def measure(store: str, reader: str, reuse: bool) -> str:
    """One line: GiB/s of float32 data read from ``store`` (in this process)."""
    from btfcl.core.memory import reuse_freed_memory
    from btfcl.io.store import read_store

    if reuse:
        reuse_freed_memory()
    btf = read_store(store)
    if reader == "zarr":
        btf.source.reader = None
    shape = btf.default_tile_shape()
    start, total = time.perf_counter(), 0
    for tile in btf.tiles(shape):
        total += tile.data.nbytes
    seconds = time.perf_counter() - start
    return (f"| {reader} | {'yes' if reuse else 'no'} | {total / 2**30 / seconds:.2f} | "
            f"{total / 2**30:.1f} | {shape[0]} x {shape[1]} |")


def main() -> None:
    if len(sys.argv) == 4:                                  # one measurement, in a child
        print(measure(sys.argv[1], sys.argv[2], sys.argv[3] == "reuse"))
        return
    store = sys.argv[1]
    print("| reader | freed memory reused | GiB/s | GiB read | tiles |\n|---|---|---|---|---|")
    for reader in ("chunks", "zarr"):
        for reuse in ("reuse", "default"):
            subprocess.run([sys.executable, "-m", "benchmarks.store_read", store, reader,
                            reuse], check=True)


if __name__ == "__main__":
    main()
