"""Tiles in flight: LocalTiles runs ``work.in_flight`` tiles at once, each in a thread with
its own solvers and scratch arrays, and yields the results in grid order; a stopped fit does
not wait for the tiles still running; the lobe models (two tiles at once) fit exactly as one
tile at a time."""

import signal
import threading
import time

import numpy as np
import pytest

from btfcl.models.driver import fit_model
from btfcl.models.fitter import FitRun, LocalTiles, TileWork
from btfcl.models.laf import LafWork
from btfcl.synth.render import synthesize


class Recording(TileWork):
    """Meets a second thread at a barrier on the first two tiles (which fails unless they run
    at once) and returns what it ran with."""

    in_flight = 2

    def __init__(self):
        self.meet = threading.Barrier(2, timeout=20)

    def build(self, device):
        return object()

    def __call__(self, tile, device, timer):
        if tile.rows.start == 0 and tile.cols.start in (0, 4):
            self.meet.wait()
        with timer.phase("work"):
            return (tile.rows.start, tile.cols.start, threading.get_ident(),
                    id(self.built(device)), id(self.scratch.array("planar", (4,))),
                    float(tile.data.sum()))


def test_two_tiles_run_at_once_in_threads_of_their_own_and_come_back_in_grid_order():
    btf = synthesize("stone", 8, seed=1)
    run = FitRun("test", btf, (4, 4), None, progress=False, log=None)
    results = list(LocalTiles().map(run, Recording(), "test", btf.tile_grid((4, 4))))
    grid = btf.tile_grid((4, 4))
    assert [(rows.start, cols.start) for rows, cols, _ in results] == \
        [(rows.start, cols.start) for rows, cols in grid]
    for rows, cols, (r, c, *_, total) in results:
        assert (r, c) == (rows.start, cols.start)
        assert total == pytest.approx(float(btf.read(rows, cols).sum()), rel=1e-6)
    threads = {thread: (built, scratch) for *_, thread, built, scratch, _ in
               (result for _, _, result in results)}
    assert len(threads) == 2                       # two threads, neither the caller's
    assert threading.get_ident() not in threads
    (built_a, scratch_a), (built_b, scratch_b) = threads.values()
    assert built_a != built_b and scratch_a != scratch_b
    assert run.timer.seconds["work"] > 0


def test_a_lobe_fit_with_two_tiles_in_flight_equals_one_tile_at_a_time(monkeypatch):
    btf = synthesize("leather", 8, seed=2)
    options = {"lobes": 1, "starts": 2, "iterations": 10}
    both = fit_model("laf", btf, tile_shape=(4, 4), **options)
    monkeypatch.setattr(LafWork, "in_flight", 1)
    single = fit_model("laf", btf, tile_shape=(4, 4), **options)
    assert both.manifest["fit"]["eps_avg"] == single.manifest["fit"]["eps_avg"]
    for name, texture in both.textures.items():
        for a, b in zip(texture.arrays, single.textures[name].arrays, strict=True):
            np.testing.assert_array_equal(a, b)


class Slow(TileWork):
    """A tile that takes far longer than the test waits."""

    in_flight = 2

    def __init__(self):
        self.release = threading.Event()

    def __call__(self, tile, device, timer):
        self.release.wait(60)
        return tile.rows.start


class Stopped(Exception):
    """What the test's signal handler raises (btfcl's CLI raises SystemExit on SIGTERM)."""


def test_a_fit_stopped_by_a_signal_does_not_wait_for_the_running_tiles():
    def stop(signum, frame):
        raise Stopped

    previous = signal.signal(signal.SIGUSR1, stop)
    btf = synthesize("stone", 8, seed=1)
    run = FitRun("test", btf, (4, 4), None, progress=False, log=None)
    work = Slow()
    results = LocalTiles().map(run, work, "test", btf.tile_grid((4, 4)))
    main = threading.main_thread().ident
    sender = threading.Timer(0.5, signal.pthread_kill, (main, signal.SIGUSR1))
    start = time.perf_counter()
    try:
        sender.start()
        with pytest.raises(Stopped):
            next(results)                 # waits on the first tile, which takes 60 s
        results.close()
        assert time.perf_counter() - start < 10
    finally:
        sender.cancel()
        signal.signal(signal.SIGUSR1, previous)
        work.release.set()
