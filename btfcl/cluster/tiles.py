"""The tiles of a fit as Dask tasks (:class:`ClusterTiles`): each task is one pass's work on
a run of tiles, on a worker that reads them from a chunked store it can reach and computes
on its own OpenCL device; the client keeps the results as they come, in any order. A task of
a worker that dies runs again on another; the pass's work is sent to each worker once."""

from __future__ import annotations

from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache

from tqdm import tqdm

from btfcl.cluster.connect import distributed
from btfcl.compute.device import get_device
from btfcl.core.btf import Btf, Tile
from btfcl.core.errors import BtfclError
from btfcl.io.store import read_store
from btfcl.models.fitter import FitRun, TileExecutor, TileWork, Timer, check_tile

SHARE_OF_REMAINING = 2     # a task takes 1 / (this x workers) of the tiles still unassigned
# a task holds its tiles' results until it ends: runs of at most this many bytes of input
# keep a worker's memory bounded and send results back while the pass goes on
RUN_BYTES = 512 * 2**20
# runs submitted but not yet taken by the client, per worker thread: one running, one queued,
# so a worker never waits for work, while the results the client holds stay bounded (its
# memory is then reused from run to run, not fresh pages)
RUNS_AHEAD = 2


@lru_cache(maxsize=8)
def _store(source: str) -> Btf:
    """The store at ``source``, opened once per worker process."""
    return read_store(source)


def run_tiles(work: TileWork, source: str, bounds: list[tuple[int, int, int, int]],
              tile_shape: tuple[int, int]) -> list[tuple[object, dict[str, float]]]:
    """On a worker: ``work`` on each tile (rows, cols) of ``bounds`` of the store ``source``,
    the next tile read in a background thread while the current one is fitted (as one
    process does); per tile its result and the seconds of its phases. An error names the
    worker."""
    try:
        btf = _store(source)
        device = get_device()
        results = []
        with ThreadPoolExecutor(max_workers=1) as reader:
            pending = reader.submit(_read, btf, bounds[0])
            for index in range(len(bounds)):
                timer = Timer()
                with timer.phase("read"):
                    tile = pending.result()
                if index + 1 < len(bounds):
                    pending = reader.submit(_read, btf, bounds[index + 1])
                check_tile(tile, btf, tile_shape)
                results.append((work(tile, device, timer), timer.seconds))
        return results
    except BtfclError as error:
        raise type(error)(f"worker {distributed.get_worker().address}: {error}") from None


def guided_runs(grid: list, workers: int, longest: int | None = None) -> list[list]:
    """``grid`` cut into runs of consecutive items, each 1 / (2 x ``workers``) of those left
    (rounded up) and at most ``longest``: long runs first, then shorter ones down to single
    items."""
    runs, start = [], 0
    while start < len(grid):
        size = -(-(len(grid) - start) // (SHARE_OF_REMAINING * max(1, workers)))
        size = min(size, longest or size)
        runs.append(grid[start:start + size])
        start += size
    return runs


def _read(btf: Btf, bounds: tuple[int, int, int, int]) -> Tile:
    return Tile(bounds[0], bounds[2], btf.read(slice(*bounds[:2]), slice(*bounds[2:])))


class ClusterTiles(TileExecutor):
    """Runs every tile of a pass on the workers of ``client``, which read the BTF from the
    chunked store at ``source`` (a path or URL all of them reach). A task fits a run of
    consecutive tiles, so that its worker reads a tile while it fits the one before; the
    runs shrink as the pass goes on (guided self-scheduling: each takes 1 / (2 x workers)
    of the tiles left), so that the workers finish together, on runs of one tile. At most
    ``RUNS_AHEAD`` runs per worker thread are submitted and not yet taken by the client."""

    def __init__(self, client: distributed.Client, source: str):
        self.client, self.source = client, source


    def map(self, run: FitRun, work: TileWork, description: str,
            grid: list[tuple[slice, slice]]) -> Iterator[tuple[slice, slice, object]]:
        shared = self.client.scatter(work, broadcast=True, hash=False)
        tile_bytes = run.btf.texel_bytes * run.tile_shape[0] * run.tile_shape[1]
        threads = sum(self.client.nthreads().values())
        runs = iter(guided_runs(grid, threads, longest=max(1, RUN_BYTES // tile_bytes)))
        futures: dict[distributed.Future, list] = {}
        completed = distributed.as_completed(loop=self.client.loop, with_results=True)

        def submit_next() -> None:
            tiles = next(runs, None)
            if tiles is not None:
                bounds = [(r.start, r.stop, c.start, c.stop) for r, c in tiles]
                future = self.client.submit(run_tiles, shared, self.source, bounds,
                                            run.tile_shape, pure=False)
                futures[future] = tiles
                completed.add(future)

        for _ in range(RUNS_AHEAD * max(1, threads)):
            submit_next()
        with tqdm(total=len(grid), desc=description, unit="tile", disable=not run.progress,
                  leave=False) as bar:
            for future, results in completed:
                tiles = futures.pop(future)
                submit_next()
                for (rows, cols), (result, seconds) in zip(tiles, results, strict=True):
                    for phase, spent in seconds.items():
                        run.timer.seconds[phase] = run.timer.seconds.get(phase, 0.0) + spent
                    bar.update()
                    yield rows, cols, result
