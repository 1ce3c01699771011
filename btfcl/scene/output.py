"""The folder ``btfcl build`` writes (docs/scenes.md): ``scene.json`` (materials, their
parameters and the build's summary, schema ``btfcl-scene``), ``scene.glsl`` and
``materials/NAME/``, and reading it back."""

from __future__ import annotations

import json
from pathlib import Path

from btfcl.core.errors import BtfclError
from btfcl.output.textures import listed_file

SCENE_FORMAT = "btfcl-scene"
SCHEMA_VERSION = 3  # 2: "sampler_arrays" for "pca_arrays"; 3: "macros" (loop bounds too)
# what read_built_scene needs is the same in all; the level filters need a version 3 library
READABLE_VERSIONS = (1, 2, 3)
SCENE_FILE = "scene.json"
LIBRARY_FILE = "scene.glsl"
CACHE_DIR = ".cache"


def read_scene_summary(folder: Path) -> dict | None:
    """The ``scene.json`` of a scene build in ``folder``; None where there is none, or it is
    not a btfcl scene."""
    try:
        summary = json.loads((Path(folder) / SCENE_FILE).read_text())
    except (OSError, ValueError):
        return None
    return summary if isinstance(summary, dict) and summary.get("format") == SCENE_FORMAT \
        else None


def read_built_scene(folder: str | Path) -> tuple[str, dict[str, Path]]:
    """The scene library's source and each material's output folder, of a complete build;
    BtfclError naming what is missing otherwise."""
    folder = Path(folder)
    summary = folder / SCENE_FILE
    try:
        scene = json.loads(summary.read_text())
        if (scene.get("format") != SCENE_FORMAT
                or scene.get("schema_version") not in READABLE_VERSIONS):
            raise ValueError(f"{SCENE_FILE} is not {SCENE_FORMAT} schema "
                             f"{' or '.join(map(str, READABLE_VERSIONS))}")
        library = listed_file(folder, scene["library"], summary).read_text()
        paths = {name: _inside(folder, entry["path"], summary)
                 for name, entry in scene["materials"].items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as error:
        raise BtfclError(f"{folder}: not a complete scene build ({error})") from None
    return library, paths


def _inside(folder: Path, relative: str, listed_in: Path) -> Path:
    """``folder / relative`` for a material path (``materials/NAME``) read from
    ``listed_in``; BtfclError when it leaves the folder."""
    path = folder / relative
    if Path(relative).is_absolute() or not path.resolve().is_relative_to(folder.resolve()):
        raise BtfclError(f"{listed_in}: material path {relative!r} leaves {folder}")
    return path
