"""The tiles of a fit as Dask tasks (:class:`ClusterTiles`): each task is one pass's work on
one tile, run on a worker that reads the tile from a chunked store it can reach and computes
on its own OpenCL device; the client keeps the results as they come, in any order. A task of
a worker that dies runs again on another; the pass's work is sent to each worker once."""

from __future__ import annotations

from collections.abc import Iterator
from functools import lru_cache

from tqdm import tqdm

from btfcl.cluster.connect import distributed
from btfcl.compute.device import get_device
from btfcl.core.btf import Btf, Tile
from btfcl.core.errors import BtfclError
from btfcl.io.store import read_store
from btfcl.models.fitter import FitRun, TileExecutor, TileWork, Timer, check_tile


@lru_cache(maxsize=8)
def _store(source: str) -> Btf:
    """The store at ``source``, opened once per worker process."""
    return read_store(source)


def run_tile(work: TileWork, source: str, bounds: tuple[int, int, int, int],
             tile_shape: tuple[int, int]) -> tuple[object, dict[str, float]]:
    """On a worker: ``work`` on the tile (rows, cols) = ``bounds`` of the store ``source``,
    and the seconds of its phases; an error names the worker."""
    try:
        btf = _store(source)
        timer = Timer()
        with timer.phase("read"):
            tile = Tile(bounds[0], bounds[2],
                        btf.read(slice(*bounds[:2]), slice(*bounds[2:])))
        check_tile(tile, btf, tile_shape)
        return work(tile, get_device(), timer), timer.seconds
    except BtfclError as error:
        raise type(error)(f"worker {distributed.get_worker().address}: {error}") from None


class ClusterTiles(TileExecutor):
    """Runs every tile of a pass on the workers of ``client``, which read the BTF from the
    chunked store at ``source`` (a path or URL all of them reach)."""

    def __init__(self, client: distributed.Client, source: str):
        self.client, self.source = client, source

    def map(self, run: FitRun, work: TileWork, description: str,
            grid: list[tuple[slice, slice]]) -> Iterator[tuple[slice, slice, object]]:
        shared = self.client.scatter(work, broadcast=True, hash=False)
        futures = {self.client.submit(run_tile, shared, self.source,
                                      (rows.start, rows.stop, cols.start, cols.stop),
                                      run.tile_shape, pure=False): (rows, cols)
                   for rows, cols in grid}
        with tqdm(total=len(grid), desc=description, unit="tile", disable=not run.progress,
                  leave=False) as bar:
            for future, (result, seconds) in distributed.as_completed(futures,
                                                                      with_results=True):
                for phase, spent in seconds.items():
                    run.timer.seconds[phase] = run.timer.seconds.get(phase, 0.0) + spent
                bar.update()
                rows, cols = futures.pop(future)
                yield rows, cols, result
