"""A built scene in the GLSL runtime: every material of a ``btfcl build`` output on a
moderngl context, compiled against the scene's own ``scene.glsl``."""

from __future__ import annotations

from pathlib import Path

from btfcl.glsl.host import RuntimeModel
from btfcl.scene.output import read_built_scene


def load_scene(ctx, folder: str | Path) -> dict[str, RuntimeModel]:
    """Every material of a scene built by ``btfcl build``, on a moderngl context, by name,
    each with a program compiled from the scene's own ``scene.glsl``."""
    library, paths = read_built_scene(folder)
    return {name: RuntimeModel(ctx, path, library) for name, path in paths.items()}
