"""How many threads the host-side work runs on (the cores this process may use), and large
array work split over them: NumPy releases the GIL in its array loops, so copies and casts
of large arrays share the cores side by side in threads."""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable
from concurrent.futures import Executor, ThreadPoolExecutor
from typing import TypeVar

import numpy as np

Result = TypeVar("Result")
# work on fewer bytes than this stays in the calling thread (starting threads costs more)
PARALLEL_BYTES = 16 * 2**20


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity where the OS reports one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def slabs(length: int, parts: int) -> list[slice]:
    """``range(length)`` cut into at most ``parts`` contiguous slices of near-equal length
    (none empty)."""
    bounds = np.linspace(0, length, max(1, min(parts, length)) + 1).astype(int)
    return [slice(int(a), int(b)) for a, b in itertools.pairwise(bounds)]


def on_every_core(work: Callable[[slice], Result], length: int,
                  threads: Executor | None = None, nbytes: int | None = None) -> list[Result]:
    """``work`` on slabs of ``range(length)``, one per usable core, side by side on
    ``threads`` (a pool of this call's own by default); the results in slab order. Work on
    ``nbytes`` (when given) under PARALLEL_BYTES runs as one slab in this thread."""
    small = nbytes is not None and nbytes < PARALLEL_BYTES
    parts = slabs(length, 1 if small else usable_cores())
    if len(parts) == 1:
        return [work(parts[0])]
    if threads is not None:
        return list(threads.map(work, parts))
    with ThreadPoolExecutor(len(parts)) as pool:
        return list(pool.map(work, parts))


def assign(out: np.ndarray, values: np.ndarray) -> None:
    """``out[...] = values`` (any cast), in slabs of the first axis on every core where both
    have one shape, do not overlap and hold PARALLEL_BYTES or more together."""
    values = np.asarray(values)
    if out.ndim == 0 or values.shape != out.shape or np.may_share_memory(out, values):
        out[...] = values
        return

    def part(rows: slice) -> None:
        out[rows] = values[rows]

    on_every_core(part, len(out), nbytes=out.nbytes + values.nbytes)
