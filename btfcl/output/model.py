"""A fitted model's output folder: EXR textures, ``manifest.json`` and per-texel maps.

Beside the model's own textures, an output holds the lookup textures of the direction sets
its runtime looks up (the spec's ``glsl.directions``; DESIGN.md): ``lookup_<set>`` (the
candidate lookup, :class:`btfcl.core.interpolation.CandidateLookup`: R x R cells over the
parabolic disc, then the candidate lists; uint16, or uint where a value needs more) and
``triangles_<set>`` (per triangle three RGBA entries: vertex A and B on the disc, vertex C and
0, 0, and the three direction indices and 0). Per-texel maps that are not textures (the lobe
models' ``lm_status``: the Levenberg-Marquardt status of each texel) are ``NAME.npy`` files
listed under the manifest's ``maps``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from btfcl import __version__
from btfcl.core.atomic import Accepts, atomic_output, read_json_object, register_folder_kind
from btfcl.core.directions import DirectionSet
from btfcl.core.errors import BtfclError, FormatError
from btfcl.core.precision import DTYPES, texel_bytes
from btfcl.output.levels import check_levels, level_layout
from btfcl.output.textures import (
    SlotLayout,
    TableLayout,
    layout_from_dict,
    listed_file,
    read_layers,
    write_layers,
)

MANIFEST = "manifest.json"
SCHEMA = "btfcl-model"
SCHEMA_VERSION = 3          # 3: LPCA means in a table of their own; 2: candidate lookups


@dataclass
class TextureSet:
    """One named texture of an output: layout, precision and the data of each array.

    ``arrays[a]`` has shape (layers, rows, cols, channels); ``levels[k - 1][a]`` that array
    at mip level k (:mod:`btfcl.output.levels`), each side halved k times.
    """

    layout: SlotLayout | TableLayout
    precision: str
    arrays: list[np.ndarray]
    content: str = ""
    levels: list[list[np.ndarray]] = field(default_factory=list)

    def _gpu_bytes(self, arrays: list[np.ndarray]) -> int:
        return sum(math.prod(a.shape[:-1]) * texel_bytes(self.precision, a.shape[-1])
                   for a in arrays)

    @property
    def nbytes(self) -> int:
        """Bytes on the GPU, atlas padding and mip levels included."""
        return sum(self._gpu_bytes(arrays) for arrays in (self.arrays, *self.levels))

    @property
    def level_bytes(self) -> int:
        """Bytes of the mip levels alone."""
        return sum(self._gpu_bytes(arrays) for arrays in self.levels)

    def at_level(self, level: int) -> TextureSet:
        """The texture as level ``level`` of the material sees it: a per-texel texture's
        level, a shared one (a table, or a texture without levels) itself."""
        if level == 0 or not self.levels:
            return self
        return TextureSet(level_layout(self.layout, level), self.precision,
                          self.levels[level - 1], self.content)


@dataclass
class ModelOutput:
    """Everything a fit produces: the manifest (without texture entries), the textures and
    per-texel maps (H, W) that are not textures."""

    manifest: dict
    textures: dict[str, TextureSet] = field(default_factory=dict)
    maps: dict[str, np.ndarray] = field(default_factory=dict)


def direction_texture_names(name: str) -> tuple[str, str]:
    """The names of the lookup and the triangle texture of direction set ``name`` (views or
    lights)."""
    return f"lookup_{name}", f"triangles_{name}"


def direction_textures(name: str, directions: DirectionSet) -> dict[str, TextureSet]:
    """The lookup and triangle textures of a direction set (``name``: views or lights)."""
    lookup_name, triangles_name = direction_texture_names(name)
    tri = directions.triangulation
    lut = tri.lookup.texture()
    rows, r = lut.shape
    lookup_layout = SlotLayout(1, rows, r, 1, 1, 1, 1, 1)
    corners = tri.points[tri.triangles]                            # (T, 3, 2)
    entries = np.zeros((len(tri.triangles), 3, 4))
    entries[:, 0] = np.concatenate([corners[:, 0], corners[:, 1]], axis=1)
    entries[:, 1, :2] = corners[:, 2]
    entries[:, 2, :3] = tri.triangles
    table = TableLayout.plan(3 * len(tri.triangles), 4)
    return {
        lookup_name: TextureSet(
            lookup_layout, "uint16" if lut.dtype == np.uint16 else "uint",
            [lut[None, :, :, None]],
            f"rows 0 to {r - 1}: per cell of the parabolic disc [-1, 1]^2 (row = y, column = "
            "x) the index of its candidate list; then the lists, row by row (triangle ids, "
            "0x8000 added to a list's last)"),
        triangles_name: TextureSet(
            table, "float", [table.pack(entries.reshape(-1, 4), "float")],
            "entry 3t: (ax, ay, bx, by); 3t+1: (cx, cy, 0, 0); 3t+2: direction indices"),
    }


def storage_summary(textures: dict[str, TextureSet], texels: int) -> dict:
    """Bytes actually stored (GPU texture memory), in total and per texel, and those of the
    mip levels, also as a share of their textures' level 0."""
    total = sum(t.nbytes for t in textures.values())
    levels = sum(t.level_bytes for t in textures.values())
    levelled = sum(t.nbytes - t.level_bytes for t in textures.values() if t.levels)
    return {"stored_bytes": total, "stored_bytes_per_texel": total / texels,
            "mip_level_bytes": levels, "mip_level_share": levels / levelled if levels else 0.0,
            "textures": {name: t.nbytes for name, t in textures.items()}}


def texture_bytes(path: str | Path, manifest: dict) -> dict[str, dict]:
    """Per texture of the output at ``path``: its precision, its layers (all arrays and
    levels), the bytes uploaded to the GPU (its texels in the precision's format, RGB as 3
    channels, mip levels and atlas padding included) and the bytes of its EXR files."""
    path = Path(path)
    result = {}
    for name, entry in manifest["textures"].items():
        layout = layout_from_dict(entry["layout"])
        listed = [entry["files"], *entry.get("levels", [])]
        shapes = [level_layout(layout, k) if k else layout for k in range(len(listed))]
        texels = sum(math.prod(shape.array_shape(a)[:-1]) for shape in shapes
                     for a in range(layout.arrays))
        files = [listed_file(path, file, path / MANIFEST)
                 for level in listed for array in level for file in array]
        result[name] = {"precision": entry["precision"], "layers": len(files),
                        "uploaded_bytes": texels * texel_bytes(entry["precision"],
                                                               layout.channels),
                        "file_bytes": sum(file.stat().st_size for file in files)}
    return result


def _listed_files(manifest: dict) -> set[str] | None:
    """The manifest and the files it lists (each texture's ``files``, a list of lists of
    names, and the ``maps``); None when the lists are not in the form btfcl writes."""
    textures, maps = manifest.get("textures", {}), manifest.get("maps", {})
    if not isinstance(textures, dict) or not isinstance(maps, dict):
        return None
    names = [MANIFEST, *maps.values()]
    for entry in textures.values():
        if not isinstance(entry, dict) or not isinstance(entry.get("levels", []), list):
            return None
        files = [entry.get("files"), *entry.get("levels", [])]
        if not all(isinstance(level, list) and all(isinstance(f, list) for f in level)
                   for level in files):
            return None
        names += [name for level in files for array in level for name in array]
    return set(names) if all(isinstance(name, str) for name in names) else None


@register_folder_kind
def _model_folder(path: Path) -> Accepts | None:
    """A model output holds its manifest and the files it lists, and no folders."""
    manifest = read_json_object(path / MANIFEST)
    if manifest is None or manifest.get("format") != SCHEMA:
        return None
    names = _listed_files(manifest)
    if names is None:
        return None
    return lambda parts, is_dir: not is_dir and len(parts) == 1 and parts[0] in names


def write_model(output: ModelOutput, path: str | Path) -> None:
    """Write the textures as EXR layers and the manifest, atomically."""
    manifest = dict(output.manifest)
    manifest.update(format=SCHEMA, schema_version=SCHEMA_VERSION,
                    software={"name": "btfcl", "version": __version__})
    entries = {}
    with atomic_output(path, directory=True) as temporary:
        temporary.mkdir()
        for name, texture in output.textures.items():
            files = [write_layers(temporary, f"{name}_{a}", array, texture.precision)
                     for a, array in enumerate(texture.arrays)]
            entries[name] = {"layout": texture.layout.to_dict(), "precision": texture.precision,
                             "files": files, "content": texture.content}
            if texture.levels:
                entries[name]["levels"] = [
                    [write_layers(temporary, f"{name}_{a}_level{k}", array, texture.precision)
                     for a, array in enumerate(arrays)]
                    for k, arrays in enumerate(texture.levels, start=1)]
        manifest["textures"] = entries
        for name, values in output.maps.items():
            np.save(temporary / f"{name}.npy", values, allow_pickle=False)
        manifest["maps"] = {name: f"{name}.npy" for name in output.maps}
        (temporary / MANIFEST).write_text(json.dumps(manifest, indent=1))


def read_manifest(path: str | Path) -> dict:
    """The manifest of a model output, checked for format and schema version."""
    path = Path(path)
    file = path / MANIFEST
    if path.exists() and not path.is_dir():
        raise FormatError(f"{path}: not a btfcl model output (a file, not an output folder)")
    try:
        manifest = json.loads(file.read_text())
    except FileNotFoundError:
        raise FormatError(f"{path}: not a btfcl model output (no {MANIFEST})") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise FormatError(f"{file}: not readable JSON ({error})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != SCHEMA:
        raise FormatError(f"{file}: 'format' must be {SCHEMA!r}")
    version = manifest.get("schema_version")
    if version != SCHEMA_VERSION:
        raise FormatError(f"{file}: schema version {version!r} is not supported (this btfcl "
                          f"reads version {SCHEMA_VERSION}; fit the material again)")
    for key in ("model", "parameters", "height", "width", "views", "lights", "textures"):
        if key not in manifest:
            raise FormatError(f"{file}: missing key {key!r}")
    return manifest


def read_map(path: str | Path, manifest: dict, name: str) -> np.ndarray:
    """A per-texel map (H, W) of an output folder, e.g. ``lm_status``."""
    path = Path(path)
    entry = manifest.get("maps", {}).get(name)
    if entry is None:
        raise FormatError(f"{path / MANIFEST}: no map {name!r} (maps: "
                          f"{', '.join(manifest.get('maps', {})) or 'none'})")
    file = listed_file(path, entry, path / MANIFEST)
    try:
        values = np.load(file, allow_pickle=False)
    except (OSError, ValueError, EOFError) as error:
        raise FormatError(f"{file}: not a readable map ({error})") from None
    expected = (int(manifest["height"]), int(manifest["width"]))
    if values.shape != expected:
        raise FormatError(f"{file}: shape {values.shape}, expected {expected}")
    return values


def read_textures(path: str | Path, manifest: dict) -> dict[str, TextureSet]:
    """Load every texture a manifest lists, checking shapes against the layouts."""
    path = Path(path)
    textures = {}
    try:
        count = mip_levels(manifest)
        check_levels(count, int(manifest["height"]), int(manifest["width"]))
    except (BtfclError, TypeError, ValueError) as error:
        raise FormatError(f"{path / MANIFEST}: {error}") from None
    for name, entry in manifest["textures"].items():
        where = f"{path / MANIFEST}: texture {name!r}"
        try:
            layout = layout_from_dict(entry["layout"])
            precision, files = entry["precision"], entry["files"]
        except (KeyError, TypeError) as error:
            raise FormatError(f"{where} lacks {error}") from None
        if precision not in DTYPES:
            raise FormatError(f"{where}: unknown precision {precision!r}")
        if len(files) != layout.arrays:
            raise FormatError(f"{where}: {len(files)} arrays listed, layout has {layout.arrays}")
        level_files = entry.get("levels", [])
        expected = count if _per_texel(name, layout, manifest) else 0
        if not isinstance(level_files, list) or len(level_files) != expected:
            raise FormatError(f"{where}: {expected} mip levels expected (the manifest's "
                              f"mip_levels for a per-texel texture, none otherwise), "
                              f"listed: {level_files!r:.60}")
        levels = []
        for level, listed in enumerate([files, *level_files]):
            if len(listed) != layout.arrays:
                raise FormatError(f"{where}: {len(listed)} arrays listed at level {level}, "
                                  f"layout has {layout.arrays}")
            shaped = level_layout(layout, level) if level else layout
            arrays = [read_layers(path, array_files, layout.channels, precision,
                                  path / MANIFEST) for array_files in listed]
            for a, array in enumerate(arrays):
                if array.shape != shaped.array_shape(a):
                    raise FormatError(f"{where}: array {a} at level {level} has shape "
                                      f"{array.shape}, layout says {shaped.array_shape(a)}")
            levels.append(arrays)
        textures[name] = TextureSet(layout, precision, levels[0], entry.get("content", ""),
                                    levels[1:])
    return textures


def mip_levels(manifest: dict) -> int:
    """The mip levels below level 0 an output has (0: none)."""
    levels = manifest.get("mip_levels", 0)
    if not isinstance(levels, int) or isinstance(levels, bool) or levels < 0:
        raise FormatError(f"manifest: mip_levels must be a whole number >= 0, not {levels!r}")
    return levels


def _per_texel(name: str, layout: SlotLayout | TableLayout, manifest: dict) -> bool:
    """Whether texture ``name`` holds per-texel slots (the textures with mip levels), not a
    table or a direction lookup."""
    lookups = {n for d in ("views", "lights") for n in direction_texture_names(d)}
    return isinstance(layout, SlotLayout) and name not in lookups and \
        (layout.height, layout.width) == (int(manifest["height"]), int(manifest["width"]))


def at_level(manifest: dict, textures: dict[str, TextureSet],
             level: int) -> tuple[dict, dict[str, TextureSet]]:
    """The manifest and textures of mip level ``level`` of an output: a smaller material of
    the same model, which every decoder reads like level 0."""
    if not 0 <= level <= mip_levels(manifest):
        raise FormatError(f"mip level {level} requested; the output has levels 0 to "
                          f"{mip_levels(manifest)}")
    if level == 0:
        return manifest, textures
    height, width = int(manifest["height"]) >> level, int(manifest["width"]) >> level
    return ({**manifest, "height": height, "width": width, "level": level},
            {name: texture.at_level(level) for name, texture in textures.items()})
