"""The folder ``btfcl build`` writes (docs/scenes.md): ``scene.json`` (materials, their
parameters and the build's summary, schema ``btfcl-scene``), ``scene.glsl`` and
``materials/NAME/``; reading it back, and loading a built scene into moderngl."""

from __future__ import annotations

import json
from pathlib import Path

from btfcl.core.errors import BtfclError
from btfcl.glsl.host import RuntimeModel

SCENE_FORMAT = "btfcl-scene"
SCHEMA_VERSION = 1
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
    try:
        scene = json.loads((folder / SCENE_FILE).read_text())
        if scene.get("format") != SCENE_FORMAT or scene.get("schema_version") != SCHEMA_VERSION:
            raise ValueError(f"{SCENE_FILE} is not {SCENE_FORMAT} schema {SCHEMA_VERSION}")
        library = (folder / scene["library"]).read_text()
        paths = {name: folder / entry["path"] for name, entry in scene["materials"].items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as error:
        raise BtfclError(f"{folder}: not a complete scene build ({error})") from None
    return library, paths


def load_scene(ctx, folder: str | Path) -> dict[str, RuntimeModel]:
    """Every material of a scene built by ``btfcl build``, on a moderngl context, by name,
    each with a program compiled from the scene's own ``scene.glsl``."""
    library, paths = read_built_scene(folder)
    return {name: RuntimeModel(ctx, path, library) for name, path in paths.items()}
