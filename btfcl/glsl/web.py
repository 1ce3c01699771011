"""A browser-friendly export of fitted models for WebGL2 hosts (``btfcl web``; the three.js
example in ``examples/web``): every texture array as one raw little-endian file (RGBA
float16 or float32, or signed normalised int8, RGB padded with alpha 1; RGB9E5 words,
uint32, for rgb9e5 textures without mip levels; R uint32 or uint16 for lookup and cluster
textures),
``materials.json`` listing them with their sizes and formats (and each mip level's file),
each material's GLSL ES 3.0
fragment shaders (on a mesh, with a light list, and the quad probe that renders texel by
texel) and the values of its size uniforms. Layout of ``materials.json``: docs/glsl-runtime.md,
"three.js"."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from btfcl.core.atomic import Accepts, atomic_output, read_json_object, register_folder_kind
from btfcl.core.errors import BtfclError
from btfcl.core.precision import rgb9e5_words
from btfcl.glsl.source import fragment_source, mesh_fragment_source, samplers, scalar_values
from btfcl.output.model import TextureSet, mip_levels, read_manifest, read_textures

WEB_FORMAT = "btfcl-web"
WEB_VERSION = 1
INDEX = "materials.json"
NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9._-]*$")     # safe in a URL path and on disk
FORMATS = {"half": ("rgba16f", np.float16), "float": ("rgba32f", np.float32),
           "uint": ("r32ui", np.uint32), "uint16": ("r16ui", np.uint16),
           "snorm8": ("rgba8snorm", np.int8), "rgb9e5": ("rgb9e5", np.uint32)}
OPAQUE = {"half": 1, "float": 1, "snorm8": 127}       # the alpha RGB textures are padded with


def _web_folder(path: Path) -> Accepts | None:
    """A web export holds its index and one folder of files per material."""
    index = read_json_object(path / INDEX)
    if index is None or index.get("format") != WEB_FORMAT:
        return None
    names = {m.get("name") for m in index.get("materials", []) if isinstance(m, dict)}
    return lambda parts, is_dir: (parts[0] == INDEX and not is_dir) or parts[0] in names


register_folder_kind(_web_folder)


def _pixels(array: np.ndarray, precision: str) -> np.ndarray:
    """One texture array (layers, rows, cols, channels) as the export stores it."""
    if precision in ("uint", "uint16"):
        return np.ascontiguousarray(array[..., :1], FORMATS[precision][1])
    if precision == "rgb9e5":
        return rgb9e5_words(array)
    rgba = np.full((*array.shape[:3], 4), OPAQUE[precision], FORMATS[precision][1])
    rgba[..., :array.shape[-1]] = array
    return rgba


def _web_precision(texture: TextureSet) -> str:
    """The precision a texture is exported in: its own, but half floats (the same values)
    for an rgb9e5 texture with mip levels, since three.js uploads the levels of an array
    texture only from RGBA data."""
    return "half" if texture.precision == "rgb9e5" and texture.levels else texture.precision


def _write(folder: Path, file: str, array: np.ndarray, precision: str) -> dict:
    """Write one texture array (or one of its mip levels) as ``folder / file``; its entry."""
    pixels = _pixels(array, precision)
    (folder / file).write_bytes(pixels.astype(pixels.dtype.newbyteorder("<")).tobytes())
    layers, rows, cols, _ = array.shape
    return {"file": file, "width": cols, "height": rows, "layers": layers}


def _material(name: str, output: Path, folder: Path, max_lights: int, filtering: str) -> dict:
    """Write one material's files into ``folder / name`` and return its index entry."""
    manifest = read_manifest(output)
    textures = read_textures(output, manifest)
    if filtering == "auto":
        filtering = "trilinear" if mip_levels(manifest) else "magnified"
    (folder / name).mkdir()
    entry_samplers = []
    for sampler in samplers(manifest):
        texture = textures[sampler.texture]
        precision = _web_precision(texture)
        arrays = []
        for index, array in enumerate(texture.arrays):
            stem = f"{name}/{sampler.texture}_{index}"
            entry = {**_write(folder, f"{stem}.bin", array, precision),
                     "format": FORMATS[precision][0]}
            entry["levels"] = [_write(folder, f"{stem}_level{k}.bin", levels[index], precision)
                               for k, levels in enumerate(texture.levels, start=1)]
            arrays.append(entry)
        entry_samplers.append({"uniform": sampler.uniform, "type": sampler.glsl_type,
                               "count": sampler.count, "arrays": arrays})
    shaders = {"mesh": mesh_fragment_source(manifest, "es300", max_lights, srgb=True,
                                            filtering=filtering),
               "mesh_linear": mesh_fragment_source(manifest, "es300", max_lights,
                                                   filtering=filtering),
               "quad": fragment_source(manifest, "es300")}
    for kind, source in shaders.items():
        (folder / name / f"{kind}.frag").write_text(source)
    return {"name": name, "model": manifest["model"], "width": int(manifest["width"]),
            "height": int(manifest["height"]), "mip_levels": mip_levels(manifest),
            "uniforms": {f"btf_{k}": list(v) if isinstance(v, tuple) else v
                         for k, v in scalar_values(manifest).items()},
            "samplers": entry_samplers, "max_lights": max_lights, "filtering": filtering,
            "shaders": {kind: f"{name}/{kind}.frag" for kind in shaders}}


def export_web(outputs: dict[str, Path], folder: str | Path, max_lights: int = 8,
               filtering: str = "auto") -> dict:
    """Write the model outputs ``outputs`` (material name -> output folder) as a web export
    in ``folder``, atomically (an existing export there is replaced), and return its index.
    Material names are letters, digits, ".", "_" and "-" (they become folder names and URL
    paths), not starting with "." or "-"; the mesh shaders take up to ``max_lights``
    lights and filter with ``filtering`` (:func:`btfcl.glsl.source.mesh_fragment_source`;
    "auto": "trilinear" for a material with mip levels, "magnified" for one without)."""
    if not outputs:
        raise BtfclError("nothing to export: give at least one model output")
    for name in outputs:
        if not NAME.match(name) or name == INDEX:
            raise BtfclError(f"material name {name!r}: use letters, digits, '.', '_' and '-' "
                             "(it becomes a folder name and a URL path)")
    with atomic_output(folder, directory=True) as temporary:
        temporary.mkdir()
        index = {"format": WEB_FORMAT, "version": WEB_VERSION,
                 "materials": [_material(name, Path(path), temporary, max_lights, filtering)
                               for name, path in outputs.items()]}
        (temporary / INDEX).write_text(json.dumps(index, indent=1))
    return index
