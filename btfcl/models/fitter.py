"""What a model supplies to the fit driver (:mod:`btfcl.models.driver`): a
:class:`ModelFitter`, which sees the fit through its :class:`FitRun` and does the work on
each tile as :class:`TileWork`, so that the tiles can run in the fitting process or on the
workers of a cluster."""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from tqdm import tqdm

from btfcl.compute.device import Device, get_device
from btfcl.core.btf import Btf, Tile
from btfcl.core.masking import count_masked
from btfcl.core.memory import Scratch, aligned_empty
from btfcl.core.metrics import NonFiniteError, check_finite
from btfcl.core.precision import KINDS, stored
from btfcl.core.threads import BackgroundThread, on_every_core
from btfcl.output.model import TextureSet
from btfcl.output.textures import SlotLayout

# float32 bytes of input per fitting tile, by default (rounded to whole chunks of a store):
# on a cluster the last tiles of a pass keep some workers busy while the others wait, so a
# tile should take seconds, not tens of them (a lobe model's 32² chunk of UBO2003 texels:
# about 5 s of one CPU core)
FIT_TILE_BYTES = 64 * 2**20

# per precision kind: the per-texel sums over (view, light) pairs of the RGB error norm
# (h, w), and the sum of squared errors over the tile
TileErrors = dict[str, tuple[np.ndarray, float]]


class Timer:
    """Seconds spent per named phase, summed over the threads that time one (tiles that run
    side by side each add their own)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self._lock = threading.Lock()

    @contextmanager
    def phase(self, name: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            spent = time.perf_counter() - start
            with self._lock:
                self.seconds[name] = self.seconds.get(name, 0.0) + spent

    def rounded(self) -> dict[str, float]:
        """Seconds per phase, to the millisecond."""
        return {k: round(v, 3) for k, v in self.seconds.items()}


class TileWork(ABC):
    """One pass's work on one texel tile, with everything it needs to run anywhere: the
    fitting process runs it, and so can a worker of a cluster it is sent to (it pickles; the
    OpenCL programs and solvers it builds stay in the process that built them, once per
    device). Calling it gives a picklable result."""

    in_flight = 1       # tiles a process works on at once (threads, LocalTiles)

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state.pop("_built", None)
        state.pop("_scratch", None)
        return state

    @property
    def scratch(self) -> Scratch:
        """Arrays this work reuses from tile to tile in this process (one set per thread)."""
        return self.__dict__.setdefault("_scratch", Scratch())

    def built(self, device: Device):
        """What :meth:`build` made for ``device``, built on first use in this process and
        thread (kernels hold their arguments: two threads cannot share one)."""
        cache = self.__dict__.setdefault("_built", {})
        key = id(device), threading.get_ident()
        if key not in cache:
            cache[key] = self.build(device)
        return cache[key]

    def build(self, device: Device):
        """The device-bound parts (kernels, solvers) the work needs; none by default."""
        return None

    @abstractmethod
    def __call__(self, tile: Tile, device: Device, timer: Timer):
        """The result for ``tile``, computed on ``device``; phases go to ``timer``."""


@dataclass
class TilePart:
    """A tile's share of the main pass: its errors per precision kind (half, float) and the
    model's values for its texels, which the fitter keeps (:meth:`ModelFitter.keep`)."""

    errors: TileErrors
    values: object


def check_tile(tile: Tile, btf: Btf, tile_shape: tuple[int, int] | None) -> Tile:
    """``tile``, or NonFiniteError naming where its first NaN or infinite value is and how
    many the whole BTF has."""
    try:
        check_finite(tile.data, tile.rows, tile.cols, "the input")
    except NonFiniteError as error:
        count = count_masked(btf, tile_shape)
        raise NonFiniteError(
            f"{error}; in all {count.samples} (view, light, texel) samples of "
            f"{count.texels} texels are not finite; `btfcl fit --mask-nonfinite` "
            "(btfcl.models.masked.fit_masked) fits such data in one process, leaving them "
            "out") from None
    return tile


class TileExecutor(ABC):
    """Where the tiles of a pass run: in the fitting process (:class:`LocalTiles`) or on a
    cluster's workers (:mod:`btfcl.cluster`)."""

    @abstractmethod
    def map(self, run: FitRun, work: TileWork, description: str,
            grid: list[tuple[slice, slice]]) -> Iterator[tuple[slice, slice, object]]:
        """(rows, cols, ``work``'s result) for every tile (rows, cols) of ``grid``, in any
        order."""


def _held_in_memory(btf: Btf) -> bool:
    """Whether ``btf``'s values are an array in memory (reading a tile is a copy)."""
    array = getattr(btf.source, "array", None)
    return isinstance(array, np.ndarray) and not isinstance(array, np.memmap)


class LocalTiles(TileExecutor):
    """The tiles in grid order in this process, read ahead in a background thread, and
    ``work.in_flight`` of them worked on at once; time spent waiting for data counts as the
    "read" phase.

    A material read from a file or store whose float32 values fit in ``memory_budget``
    bytes is read once: the first pass keeps its tiles, and later passes over them (PCA's
    projection after its Gram pass, LPCA's assignment after its training set) take them
    from memory. By default (0) every pass reads: keeping costs fresh memory, which on
    virtual machines that hand freed pages back to the host is slower to touch than
    decoding a local store again (docs/user-guide.md, "Memory").
    """

    def __init__(self, memory_budget: int = 0):
        self.memory_budget = memory_budget
        self._kept: dict[tuple[int, int, int, int], np.ndarray] = {}
        self._kept_of: Btf | None = None

    def _tiles(self, btf: Btf, grid: list[tuple[slice, slice]]) -> Iterator[Tile]:
        def key(rows: slice, cols: slice) -> tuple[int, int, int, int]:
            return rows.start, rows.stop, cols.start, cols.stop

        if self._kept_of is btf and all(key(*tile) in self._kept for tile in grid):
            for rows, cols in grid:
                yield Tile(rows.start, cols.start, self._kept[key(rows, cols)])
            return
        keep = btf.nbytes <= self.memory_budget and not _held_in_memory(btf)
        if keep and self._kept_of is not btf:
            self._kept, self._kept_of = {}, btf
        for tile in btf.tiles(prefetch=True, grid=grid):
            if keep:
                self._kept[key(tile.rows, tile.cols)] = tile.data
            yield tile

    def map(self, run: FitRun, work: TileWork, description: str,
            grid: list[tuple[slice, slice]]) -> Iterator[tuple[slice, slice, object]]:
        """The results in grid order."""
        with tqdm(total=len(grid), desc=description, unit="tile",
                  disable=not run.progress, leave=False) as bar:
            for tile, result in _results(run, work, _checked(run, self._tiles(run.btf, grid))):
                yield tile.rows, tile.cols, result
                bar.update()


def _checked(run: FitRun, tiles: Iterator[Tile]) -> Iterator[Tile]:
    """``tiles`` checked against the run's data, the time waiting for them counted as the
    "read" phase."""
    while True:
        with run.timer.phase("read"):
            tile = next(tiles, None)
        if tile is None:
            return
        yield check_tile(tile, run.btf, run.tile_shape)


def _results(run: FitRun, work: TileWork, tiles: Iterator[Tile]
             ) -> Iterator[tuple[Tile, object]]:
    """(tile, ``work``'s result) in the order of ``tiles``: in this thread, or with
    ``work.in_flight`` above 1 that many tiles at once, each on a thread of its own in turn
    (the device runs one tile's kernels while the host works on another's results). The
    threads are BackgroundThreads: a signal's exception is not held up by the tiles still
    running (they end on their own)."""
    if work.in_flight == 1:
        for tile in tiles:
            yield tile, work(tile, run.device, run.timer)
        return
    threads = [BackgroundThread(f"btfcl tile {i}") for i in range(work.in_flight)]
    running: deque[tuple[Tile, Future]] = deque()
    try:
        for index, tile in enumerate(tiles):
            thread = threads[index % len(threads)]
            running.append((tile, thread.submit(work, tile, run.device, run.timer)))
            if len(running) == len(threads):
                tile, result = running.popleft()
                yield tile, result.result()
        while running:
            tile, result = running.popleft()
            yield tile, result.result()
    finally:
        for thread in threads:
            thread.shutdown(wait=False)


class FitRun:
    """What one fit shares with its fitter: the model's name, the data, the tile shape, the
    OpenCL device (opened when first used), where the tiles run, the phase timer, progress
    bars and the log."""

    def __init__(self, model: str, btf: Btf, tile_shape: tuple[int, int],
                 device: Device | None, progress: bool, log: Callable[[str], None] | None,
                 executor: TileExecutor | None = None):
        self.model, self.btf, self.tile_shape = model, btf, tile_shape
        self._device = device
        self.executor = executor or LocalTiles()
        self.timer = Timer()
        self.progress = progress
        self.log = log or (lambda line: None)

    @cached_property
    def device(self) -> Device:
        return self._device or get_device()

    def map_tiles(self, work: TileWork,
                  description: str) -> Iterator[tuple[slice, slice, object]]:
        """(rows, cols, result) of ``work`` on every tile, wherever the run's tiles run, in
        any order."""
        return self.executor.map(self, work, description,
                                 self.btf.tile_grid(self.tile_shape))


class ModelFitter(ABC):
    """The part of a fit that is the model's own. The driver makes one per fit with the
    checked options, calls :meth:`prepare` (passes over the data before the main one, each
    through ``run.map_tiles``), then runs :meth:`tile_work` on every tile and gives each
    tile's values to :meth:`keep`, then asks for :meth:`textures` in the chosen precision.

    Attributes a model may override: ``tile_bytes`` (float32 input bytes per tile by
    default), ``main_pass`` (the progress bar of the main pass, default the model's name),
    ``precision_of`` (what the chosen precision applies to, for the log), ``kinds`` (the
    precisions the main pass measures the error of, fewest bytes first, "float" last:
    :data:`btfcl.core.precision.KINDS` by default), ``half_ranged`` (those of them that
    store some values in half floats, refused where a value exceeds their range) and
    ``mip_rule``,
    how the fit's mip levels are made (:func:`btfcl.models.driver.add_levels`): "filtered"
    (the per-texel textures area-filtered, exact for a model linear in them), "refitted"
    (each level fitted to the area-filtered data by :meth:`level_fitter`) or "projected"
    (the same, keeping what the levels share).
    """

    tile_bytes: int = FIT_TILE_BYTES
    main_pass: str = ""
    precision_of: str = "textures"
    kinds: tuple[str, ...] = KINDS
    half_ranged: tuple[str, ...] = ("half",)
    mip_rule: str = "refitted"

    def __init__(self, run: FitRun, options: dict):
        self.run, self.options = run, options

    def prepare(self) -> None:  # noqa: B027 (a hook: most models need no preparation)
        """Work before the main pass (fitting a shared basis, say); none by default."""

    @abstractmethod
    def tile_work(self) -> TileWork:
        """The main pass's work: a tile's :class:`TilePart`."""

    @abstractmethod
    def keep(self, rows: slice, cols: slice, values) -> None:
        """Store the values of the tile (rows, cols) (``TilePart.values``)."""

    @abstractmethod
    def textures(self, precision: str) -> dict[str, TextureSet]:
        """The model's textures, those whose precision is chosen in ``precision``."""

    @abstractmethod
    def largest(self) -> float:
        """The largest magnitude among the values whose precision is chosen."""

    def level_slots(self, arrays: list[np.ndarray], layout: SlotLayout,
                    precision: str) -> list[np.ndarray]:
        """A filtered mip level of a per-texel texture (its float ``arrays``, placed by the
        level's ``layout``) as a texture of ``precision`` stores it."""
        return [stored(a, precision) for a in arrays]

    def level_fitter(self, run: FitRun) -> ModelFitter:
        """The fitter of a mip level, ``run`` over its area-filtered data: by default a new
        fit with the same options. A model whose levels share textures with level 0 (a
        table) returns one that keeps them."""
        return type(self)(run, self.options)

    def parameters(self) -> dict:
        """The manifest's ``parameters``: the options, unless the model records others."""
        return dict(self.options)

    def summary(self, precision: str) -> dict:
        """Model-specific fields of the manifest's ``fit`` summary, for the textures of
        ``precision`` (the chosen one)."""
        return {}

    def maps(self, precision: str) -> dict[str, np.ndarray]:
        """Per-texel maps (H, W) written beside the textures of ``precision``
        (``NAME.npy``)."""
        return {}

    def note(self, precision: str) -> str:
        """A clause appended to the fit's log line."""
        return ""


def planar_tile(tile: np.ndarray, width: int, scratch: Scratch | None = None) -> np.ndarray:
    """Planar copy (V, L, 3, n) of a tile (V, L, h, w, 3), the layout the kernels vectorise
    over texels in; n is the texel count rounded up to ``width``, with zero padding. With
    ``scratch``, the copy is that thread's array "planar", reused from the last tile."""
    nv, nl, h, w, _ = tile.shape
    n = -(-(h * w) // width) * width
    shape = (nv, nl, 3, n)
    planar = scratch.array("planar", shape) if scratch else aligned_empty(shape)
    texels = tile.reshape(nv, nl, h * w, 3).transpose(0, 1, 3, 2)

    def copy(views: slice) -> None:              # a strided gather: slabs on every core
        planar[views, ..., : h * w] = texels[views]
        planar[views, ..., h * w:] = 0

    on_every_core(copy, nv, nbytes=planar.nbytes)
    return planar


def planar_images(planar: np.ndarray, h: int, w: int) -> np.ndarray:
    """Planar (..., 3, n) -> images (..., h, w, 3), dropping the padding texels."""
    return np.moveaxis(planar[..., : h * w], -2, -1).reshape(*planar.shape[:-2], h, w, 3)
