"""What every fitted model shares: its manifest fields, the fit's error accounting, and the
reference decoder's interface with interpolation between measured directions."""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from tqdm import tqdm

from btfcl.core.btf import Btf, Tile
from btfcl.core.directions import DirectionSet
from btfcl.core.errors import BtfclError
from btfcl.core.interpolation import lookup_weights
from btfcl.core.masking import count_masked
from btfcl.core.metrics import NonFiniteError, check_finite
from btfcl.output.model import (
    ModelOutput,
    TextureSet,
    direction_textures,
    storage_summary,
)

FIT_TILE_BYTES = 64 * 2**20     # float32 bytes of input per fitting tile
HALF_MAX = 65504.0              # the largest half float
HALF_TOLERANCE = 0.01           # half floats are used when eps grows by at most 1%


def model_output(btf: Btf, model: str, parameters: dict, textures: dict[str, TextureSet],
                 paper_storage: dict, fit: dict) -> ModelOutput:
    """A fit's output: its textures plus both direction sets' lookup textures, and the
    manifest fields every model writes (storage counted over all textures)."""
    textures = {**textures, **direction_textures("views", btf.views),
                **direction_textures("lights", btf.lights)}
    manifest = {
        "model": model, "parameters": parameters,
        "height": btf.height, "width": btf.width,
        "views": btf.views.to_dict(), "lights": btf.lights.to_dict(),
        "value_scale": btf.value_scale,
        "provenance": btf.provenance,
        "storage": {**paper_storage, **storage_summary(textures, btf.height * btf.width)},
        "fit": fit,
    }
    return ModelOutput(manifest, textures)


def planar_tile(tile: np.ndarray, width: int) -> np.ndarray:
    """Planar copy (V, L, 3, n) of a tile (V, L, h, w, 3); n is the texel count rounded up to
    ``width``, with zero padding."""
    nv, nl, h, w, _ = tile.shape
    n = -(-(h * w) // width) * width
    planar = np.zeros((nv, nl, 3, n), dtype=np.float32)
    planar[..., : h * w] = tile.reshape(nv, nl, h * w, 3).transpose(0, 1, 3, 2)
    return planar


def planar_images(planar: np.ndarray, h: int, w: int) -> np.ndarray:
    """Planar (..., 3, n) -> images (..., h, w, 3), dropping the padding texels."""
    return np.moveaxis(planar[..., : h * w], -2, -1).reshape(*planar.shape[:-2], h, w, 3)


class Timer:
    """Seconds spent per named phase."""

    def __init__(self):
        self.seconds: dict[str, float] = {}

    @contextmanager
    def phase(self, name: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start

    def rounded(self) -> dict[str, float]:
        """Seconds per phase, to the millisecond."""
        return {k: round(v, 3) for k, v in self.seconds.items()}


def timed_tiles(btf: Btf, tile_shape: tuple[int, int], timer: Timer, description: str,
                progress: bool) -> Iterator[Tile]:
    """The BTF's tiles, read ahead in a background thread; time spent waiting for data
    counts as the "read" phase. NaN or infinite input stops the fit with an error naming
    where."""
    tiles = btf.tiles(tile_shape, prefetch=True)
    with tqdm(total=len(btf.tile_grid(tile_shape)), desc=description, unit="tile",
              disable=not progress, leave=False) as bar:
        while True:
            with timer.phase("read"):
                tile = next(tiles, None)
            if tile is None:
                return
            try:
                check_finite(tile.data, tile.rows, tile.cols, "the input")
            except NonFiniteError as error:
                count = count_masked(btf, tile_shape)
                raise NonFiniteError(
                    f"{error}; in all {count.samples} (view, light, texel) samples of "
                    f"{count.texels} texels are not finite; fit with --mask-nonfinite "
                    "(btfcl.models.masked.fit_masked) to leave them out") from None
            yield tile
            bar.update()


class ErrorAccumulator:
    """The paper's eps per texel and the RMSE of a model whose textures are stored as half
    or as float, accumulated tile by tile, so the fit can choose the precision."""

    KINDS = ("half", "float")

    def __init__(self, height: int, width: int):
        self.eps = {k: np.zeros((height, width)) for k in self.KINDS}
        self.squared = dict.fromkeys(self.KINDS, 0.0)
        self.values = dict.fromkeys(self.KINDS, 0)

    def add(self, kind: str, rows: slice, cols: slice, eps_sum: np.ndarray,
            squared_sum: float, pairs: int) -> None:
        """Record texels (rows, cols): ``eps_sum`` (h, w) sums over the ``pairs`` measured
        (view, light) pairs of the RGB error norm; ``squared_sum`` the sum of squared errors."""
        self.eps[kind][rows, cols] = eps_sum / pairs
        self.squared[kind] += float(squared_sum)
        self.values[kind] += eps_sum.size * pairs * 3

    def summary(self, kind: str) -> dict:
        eps = self.eps[kind]
        return {"eps_avg": float(eps.mean()), "eps_min": float(eps.min()),
                "eps_max": float(eps.max()),
                "rmse": float(np.sqrt(self.squared[kind] / max(self.values[kind], 1)))}

    def choose_precision(self, requested: str, fits_half: bool) -> str:
        """``requested`` ("half"/"float"), or for "auto" half when eps grows by <= 1%.

        BtfclError when half is requested for values beyond the half-float range.
        """
        if requested == "half" and not fits_half:
            raise BtfclError(f"the model's values exceed the half-float range (|x| > "
                             f"{HALF_MAX:g}); use --precision float or auto")
        if requested != "auto":
            return requested
        half, full = self.eps["half"].mean(), self.eps["float"].mean()
        return "half" if fits_half and half <= (1 + HALF_TOLERANCE) * full + 1e-12 else "float"

    def report(self, precision: str) -> dict:
        """The fit's error summary for the manifest: the exported model's, and both."""
        return {**self.summary(precision), "precision": precision,
                "as_half": self.summary("half"), "as_float": self.summary("float")}


def check_precision(precision: str) -> None:
    """BtfclError unless ``precision`` is a texture precision a fit accepts."""
    if precision not in ("auto", "half", "float"):
        raise BtfclError(f"precision must be auto, half or float, got {precision!r}")


class FittedModel(ABC):
    """A model read back from its output folder: the NumPy reference decoder.

    Values come back in float64, decoded from the exported (quantized) textures.
    """

    name: str

    def __init__(self, path: Path, manifest: dict, textures: dict[str, TextureSet]):
        self.path = path
        self.manifest = manifest
        self.textures = textures
        self.views = DirectionSet.from_dict(manifest["views"])
        self.lights = DirectionSet.from_dict(manifest["lights"])
        self._lookups: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.height = int(manifest["height"])
        self.width = int(manifest["width"])
        self.parameters = manifest["parameters"]

    def lookup(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lookup (R, R), corners (T, 3, 2), vertices (T, 3)) of the ``views`` or ``lights``:
        from the output's lookup textures, or for an output that leaves them out (its
        runtime never looks them up) from the stored triangulation."""
        if name not in self._lookups:
            if f"lookup_{name}" in self.textures:
                self._lookups[name] = _stored_lookup(self.textures, name)
            else:
                tri = getattr(self, name).triangulation
                self._lookups[name] = (tri.lookup, tri.points[tri.triangles], tri.triangles)
        return self._lookups[name]

    @abstractmethod
    def decode(self, rows: slice, cols: slice, views: np.ndarray,
               lights: np.ndarray) -> np.ndarray:
        """Values at measured index pairs (views[p], lights[p]): shape (P, h, w, 3)."""

    def measured(self, rows: slice, cols: slice) -> np.ndarray:
        """Values at every measured (view, light) pair: shape (V, L, h, w, 3)."""
        nv, nl = len(self.views), len(self.lights)
        v, li = np.meshgrid(np.arange(nv), np.arange(nl), indexing="ij")
        out = self.decode(rows, cols, v.ravel(), li.ravel())
        return out.reshape(nv, nl, *out.shape[1:])

    def render(self, view, light, rows: slice | None = None,
               cols: slice | None = None) -> np.ndarray:
        """BTF(x, v, l) for any unit view and light direction: shape (h, w, 3).

        Blends the model's outputs at the 3 x 3 neighbouring measured pairs with weights
        w_v w_l from the lookup procedure on the output's stored lookup textures, exactly as
        the GLSL runtime does (:func:`btfcl.core.interpolation.lookup_weights`); a light at or
        below the horizon gives 0.
        """
        rows = rows or slice(0, self.height)
        cols = cols or slice(0, self.width)
        view = np.asarray(view, dtype=np.float64)
        light = np.asarray(light, dtype=np.float64)
        shape = (rows.stop - rows.start, cols.stop - cols.start, 3)
        if light[2] <= 0:
            return np.zeros(shape)
        view_ids, view_w = lookup_weights(*self.lookup("views"), view[None])
        light_ids, light_w = lookup_weights(*self.lookup("lights"), light[None])
        v, li = np.meshgrid(view_ids[0], light_ids[0], indexing="ij")
        weights = (view_w[0][:, None] * light_w[0][None, :]).ravel()
        values = self.decode(rows, cols, v.ravel(), li.ravel())
        return np.einsum("p,p...->...", weights, values)

    def btf(self) -> Btf:
        """The model at its measured directions, as a lazily decoded BTF."""
        return Btf(ModelSource(self), self.views, self.lights,
                   value_scale=float(self.manifest.get("value_scale", 1.0)),
                   provenance={"format": "model", "model": self.name, "path": str(self.path)})


def _stored_lookup(textures: dict[str, TextureSet],
                   name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lookup (R, R), corners (T, 3, 2), vertices (T, 3)) from an output's textures."""
    lookup = textures[f"lookup_{name}"].arrays[0][0, :, :, 0]
    table = textures[f"triangles_{name}"]
    entries = table.layout.unpack(table.arrays[0]).astype(np.float64).reshape(-1, 3, 4)
    corners = np.stack([entries[:, 0, :2], entries[:, 0, 2:], entries[:, 1, :2]], axis=1)
    vertices = np.rint(entries[:, 2, :3]).astype(np.int64)
    return lookup, corners, vertices


class ModelSource:
    """Texel source decoding a fitted model at its measured directions."""

    def __init__(self, model: FittedModel):
        self.model = model

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        m = self.model
        return len(m.views), len(m.lights), m.height, m.width, 3

    def read(self, rows: slice, cols: slice) -> np.ndarray:
        return self.model.measured(rows, cols).astype(np.float32)
