"""Texture layouts within OpenGL 3.3's guaranteed limits, and their EXR files.

Two layouts cover every model:

- **slots**: ``count`` equally sized images (the material's H x W texels, 1-4 channels),
  packed as tiles of atlas layers of up to ``MAX_ARRAYS`` texture arrays. Slot ``s`` lies in
  array ``s // (tiles * layers)``, layer ``(s // tiles) % layers``, tile ``s % tiles``, tiles
  running left to right, then top to bottom.
- **tables**: ``entries`` vectors of 1-4 channels stored row by row in the layers of one
  texture array: entry ``e`` is texel ``(e % width, (e // width) % rows)`` of layer
  ``e // (width * rows)``.

The GLSL helpers in ``runtime_glsl/btf_texture.glsl`` compute the same addresses from the
textures' sizes, so a layout needs no parameters beyond the material's size. Each layer is
stored as one EXR image, rows top to bottom as in the arrays.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import OpenEXR

from btfcl.core.errors import BtfclError, FormatError
from btfcl.core.precision import DTYPES, FILE_DTYPES
from btfcl.core.threads import on_every_core

MAX_SIZE = 1024        # GL_MAX_TEXTURE_SIZE guaranteed by OpenGL 3.3 and OpenGL ES 3.0
MAX_LAYERS = 256       # GL_MAX_ARRAY_TEXTURE_LAYERS guaranteed by both
MAX_ARRAYS = 4         # texture arrays one slot set may span (see btf_pca.glsl)
CHANNELS = "RGBA"


class LayoutError(BtfclError):
    """Data that does not fit the guaranteed texture limits."""


@dataclass(frozen=True)
class SlotLayout:
    """Placement of ``count`` images of ``height`` x ``width`` texels."""

    count: int
    height: int
    width: int
    channels: int
    tiles_x: int
    tiles_y: int
    layers: int            # layers per array (the last array may use fewer)
    arrays: int

    @classmethod
    def plan(cls, count: int, height: int, width: int, channels: int) -> SlotLayout:
        """The layout with the fewest arrays and layers; LayoutError when nothing fits."""
        if height > MAX_SIZE or width > MAX_SIZE:
            raise LayoutError(
                f"textures of {width} x {height} texels exceed the {MAX_SIZE} texels a side "
                "that OpenGL 3.3 guarantees; fit a lower resolution"
            )
        most_x, most_y = MAX_SIZE // width, MAX_SIZE // height
        layers = math.ceil(count / (most_x * most_y))
        # the smallest atlas that still holds every slot in that many layers
        needed = math.ceil(count / layers)
        tiles_x = min(most_x, needed)
        tiles_y = math.ceil(needed / tiles_x)
        arrays = math.ceil(layers / MAX_LAYERS)
        if arrays > MAX_ARRAYS:
            raise LayoutError(
                f"{count} images of {width} x {height} texels need {layers} layers of "
                f"{tiles_x} x {tiles_y} tiles, more than {MAX_ARRAYS} arrays of {MAX_LAYERS}; "
                "use fewer components or a lower resolution"
            )
        return cls(count, height, width, channels, tiles_x, tiles_y,
                   math.ceil(layers / arrays), arrays)

    @property
    def per_layer(self) -> int:
        """Slots in one layer (tiles of the atlas)."""
        return self.tiles_x * self.tiles_y

    @property
    def layer_shape(self) -> tuple[int, int]:
        """(rows, cols) of one layer."""
        return self.tiles_y * self.height, self.tiles_x * self.width

    def array_shape(self, array: int) -> tuple[int, int, int, int]:
        """(layers, rows, cols, channels) of texture array ``array``."""
        return (self.array_layers(array), *self.layer_shape, self.channels)

    def array_layers(self, array: int) -> int:
        """Layers used by texture array ``array``."""
        total = math.ceil(self.count / self.per_layer)
        return min(self.layers, total - array * self.layers)

    def tile_of(self, slot: int | np.ndarray) -> tuple:
        """(array, layer, tile row, tile column) of a slot, or of each slot of an int
        array (four arrays)."""
        layer_index, tile = divmod(slot, self.per_layer)
        array, layer = divmod(layer_index, self.layers)
        return array, layer, *divmod(tile, self.tiles_x)

    def location(self, slot: int) -> tuple[int, int, int, int]:
        """(array, layer, first row, first column) of a slot."""
        array, layer, ty, tx = self.tile_of(slot)
        return array, layer, ty * self.height, tx * self.width

    def allocate(self, precision: str) -> list[np.ndarray]:
        """Zeroed arrays of shape (layers, rows, cols, channels), one per texture array."""
        dtype = DTYPES[precision]
        return [np.zeros(self.array_shape(a), dtype) for a in range(self.arrays)]

    def put(self, arrays: list[np.ndarray], slot: int, rows: slice, cols: slice,
            values: np.ndarray) -> None:
        """Write ``values`` (h, w, channels) at texels (rows, cols) of slot ``slot``."""
        array, layer, row0, col0 = self.location(slot)
        arrays[array][layer, row0 + rows.start:row0 + rows.stop,
                      col0 + cols.start:col0 + cols.stop] = values

    def put_many(self, arrays: list[np.ndarray], slots: np.ndarray, rows: slice, cols: slice,
                 values: np.ndarray) -> None:
        """Write ``values`` (k, h, w, channels) at texels (rows, cols) of the k ``slots``, one
        indexed copy per texture array (a tile's images of every slot at once)."""
        array, layer, ty, tx = self.tile_of(np.asarray(slots))
        for a in np.unique(array):
            pick = array == a
            # (layers, tiles_y, H, tiles_x, W, channels): a view, the slot's tile indexed
            tiled = arrays[a].reshape(arrays[a].shape[0], self.tiles_y, self.height,
                                      self.tiles_x, self.width, self.channels)
            tiled[layer[pick], ty[pick], rows, tx[pick], cols] = values[pick]

    def get(self, arrays: list[np.ndarray], slot: int, rows: slice, cols: slice) -> np.ndarray:
        """The texels (rows, cols) of slot ``slot``, shape (h, w, channels)."""
        array, layer, row0, col0 = self.location(slot)
        return arrays[array][layer, row0 + rows.start:row0 + rows.stop,
                             col0 + cols.start:col0 + cols.stop]

    def to_dict(self) -> dict:
        """JSON-ready form, read back by :func:`layout_from_dict`."""
        return {"kind": "slots", **asdict(self)}


@dataclass(frozen=True)
class TableLayout:
    """Placement of ``entries`` vectors of ``channels`` values in one texture array."""

    entries: int
    channels: int
    width: int
    rows: int
    layers: int

    @classmethod
    def plan(cls, entries: int, channels: int) -> TableLayout:
        """The layout of fewest layers, each of the fewest rows that hold the entries (at
        most MAX_SIZE x MAX_SIZE): less than a row per layer is padding."""
        width = min(MAX_SIZE, max(1, entries))
        layers = max(1, math.ceil(entries / (width * MAX_SIZE)))
        rows = max(1, math.ceil(entries / (width * layers)))
        if layers > MAX_LAYERS:
            raise LayoutError(f"a table of {entries} entries needs {layers} layers of "
                              f"{MAX_SIZE} x {MAX_SIZE}, more than {MAX_LAYERS}")
        return cls(entries, channels, width, rows, layers)

    @property
    def arrays(self) -> int:
        """A table is one texture array."""
        return 1

    def array_shape(self, array: int) -> tuple[int, int, int, int]:
        """(layers, rows, width, channels) of the table's texture array."""
        return self.layers, self.rows, self.width, self.channels

    def pack(self, values: np.ndarray, precision: str) -> np.ndarray:
        """Values (entries, channels) as an array of shape (layers, rows, width, channels)."""
        values = np.asarray(values).reshape(self.entries, self.channels)
        flat = np.zeros((self.layers * self.rows * self.width, self.channels),
                        DTYPES[precision])
        flat[: self.entries] = values
        return flat.reshape(self.layers, self.rows, self.width, self.channels)

    def unpack(self, packed: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`pack`: shape (entries, channels)."""
        return packed.reshape(-1, self.channels)[: self.entries]

    def to_dict(self) -> dict:
        """JSON-ready form, read back by :func:`layout_from_dict`."""
        return {"kind": "table", **asdict(self)}


def layout_from_dict(data: dict) -> SlotLayout | TableLayout:
    """Inverse of ``to_dict`` for either layout."""
    fields = {k: int(v) for k, v in data.items() if k != "kind"}
    try:
        if data.get("kind") == "slots":
            return SlotLayout(**fields)
        if data.get("kind") == "table":
            return TableLayout(**fields)
    except TypeError as error:
        raise FormatError(f"bad texture layout {data}: {error}") from None
    raise FormatError(f"unknown texture layout kind {data.get('kind')!r}")


def write_layers(folder: Path, name: str, layers: np.ndarray, precision: str) -> list[str]:
    """Write each layer (rows, cols, channels) of one texture array as an EXR file, layers
    side by side on every core."""
    channels = layers.shape[-1]
    dtype = FILE_DTYPES.get(precision, DTYPES[precision])
    files = [f"{name}_{index:03d}.exr" for index in range(len(layers))]

    def write_slab(indices: slice) -> None:     # a gigabyte per PCA fit: slabs on every core
        for index in range(indices.start, indices.stop):
            pixels = {CHANNELS[c]: np.ascontiguousarray(layers[index, ..., c], dtype)
                      for c in range(channels)}
            # uncompressed: model textures are noise-like, ZIP saved 20% at 16x the write time
            header = {"compression": OpenEXR.NO_COMPRESSION, "type": OpenEXR.scanlineimage}
            OpenEXR.File(header, pixels).write(str(folder / files[index]))

    on_every_core(write_slab, len(layers), nbytes=layers.nbytes)
    return files


def listed_file(folder: Path, name: object, listed_in: Path) -> Path:
    """``folder / name`` for a file name read from ``listed_in`` (a manifest); FormatError
    unless ``name`` is a plain file name that stays inside ``folder``."""
    if not isinstance(name, str):
        raise FormatError(f"{listed_in}: file name {name!r} is not a string")
    separators = {"/", "\\", os.sep, os.altsep} - {None}
    if name in ("", ".", "..") or "\0" in name or any(s in name for s in separators) \
            or Path(name).is_absolute():
        raise FormatError(f"{listed_in}: file name {name!r} is not a plain file name in "
                          f"{folder} (it is empty, absolute, '..' or holds a path separator)")
    path = folder / name
    try:
        inside = path.resolve().is_relative_to(folder.resolve())
    except (OSError, RuntimeError):      # RuntimeError: a symlink loop
        inside = False
    if not inside:
        raise FormatError(f"{listed_in}: file name {name!r} resolves outside {folder}")
    return path


def _layer_pixels(path: Path, channels: int) -> np.ndarray:
    """The first ``channels`` channels (CHANNELS) of the EXR layer at ``path``: shape
    (rows, cols, channels), interleaved by OpenEXR where it groups them (R, G, B and A)."""
    try:
        with OpenEXR.File(str(path)) as exr:
            found = {k: v.pixels for k, v in exr.channels().items()}
    except Exception as error:  # OpenEXR raises plain exceptions for damaged files
        raise FormatError(f"{path}: cannot read texture layer ({error})") from None
    names = CHANNELS[:channels]
    for key, pixels in found.items():     # a group holding the channels wanted, in order
        if len(key) > 1 and key.startswith(names):
            return pixels[..., :channels]
    missing = [c for c in names if c not in found]
    if missing:
        raise FormatError(f"{path}: texture layer lacks channel(s) {', '.join(missing)}")
    return np.stack([found[c] for c in names], axis=-1)


def read_layers(folder: Path, files: list[str], channels: int, precision: str,
                listed_in: Path | None = None) -> np.ndarray:
    """Read EXR layers written by :func:`write_layers`: shape (layers, rows, cols, channels).

    The names ``files`` (listed in ``listed_in``, the folder's manifest) are checked with
    :func:`listed_file` before any is opened."""
    paths = [listed_file(folder, file, listed_in or folder) for file in files]
    if not paths:
        raise FormatError(f"{listed_in or folder}: a texture array lists no layer files")
    stacked = None
    for index, path in enumerate(paths):
        layer = _layer_pixels(path, channels)
        if stacked is None:             # the layers go straight into one array
            stacked = np.empty((len(paths), *layer.shape), layer.dtype)
        if layer.shape != stacked.shape[1:]:
            raise FormatError(f"{folder}: texture layers {files} differ in size: {path.name} "
                              f"holds {layer.shape[:2]}, {paths[0].name} "
                              f"{stacked.shape[1:3]}")
        stacked[index] = layer
    if stacked.dtype.kind == "u" and stacked.size and \
            stacked.max() > np.iinfo(DTYPES[precision]).max:
        raise FormatError(f"{folder}: texture layers {files} hold values beyond {precision}")
    return stacked.astype(DTYPES[precision], copy=False)
