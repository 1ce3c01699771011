"""How many threads the host-side work runs on (the cores this process may use), and large
array work split over them: NumPy releases the GIL in its array loops, so copies and casts
of large arrays share the cores side by side in threads."""

from __future__ import annotations

import itertools
import os
import queue
import threading
from collections.abc import Callable
from concurrent.futures import Executor, Future, ThreadPoolExecutor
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


class BackgroundThread(Executor):
    """One daemon thread running the calls submitted to it in order (a tile read ahead, a
    checkpoint file written behind). Unlike a ThreadPoolExecutor it is not waited for when a
    ``with`` block ends in an exception, nor at the interpreter's exit: the exception of a
    signal (SIGTERM, Ctrl-C) may interrupt the main thread while it holds one of an
    executor's locks, and waiting for a thread that then needs that lock never ends. Its
    queue is the C ``SimpleQueue``, which a signal cannot interrupt half-way."""

    def __init__(self, name: str):
        self._calls: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, fn: Callable[..., Result], /, *args, **kwargs) -> Future:
        future: Future = Future()
        self._calls.put((future, fn, args, kwargs))
        return future

    def _run(self) -> None:
        while (call := self._calls.get()) is not None:
            future, fn, args, kwargs = call
            if future.set_running_or_notify_cancel():
                try:
                    future.set_result(fn(*args, **kwargs))
                except BaseException as error:      # handed to the caller of result()
                    future.set_exception(error)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Stop after the calls submitted so far; ``wait`` for them."""
        self._calls.put(None)
        if wait:
            self._thread.join()

    def __exit__(self, exc_type, exc_value, traceback) -> None:
        self.shutdown(wait=exc_type is None)
