"""Mip levels of an output's per-texel textures.

Level k of a material of H x W texels has H / 2^k x W / 2^k texels; a slot texture keeps its
atlas (the same tiles and layers), each side halved per level, so that level k of the
texture is level k of the same GL texture array, where a slot begins at its level-0 origin
halved k times (``btf_level_address``). Levels therefore stop where H or W becomes odd, so
that every halving is exact. Tables (per direction,
per cluster) are shared by all levels and have none.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from btfcl.core.errors import BtfclError
from btfcl.output.textures import SlotLayout


def level_count(height: int, width: int) -> int:
    """Mip levels below level 0 a material of ``height`` x ``width`` texels can have: halve
    while both sides are even."""
    count = 0
    while height % 2 == 0 and width % 2 == 0:
        height, width, count = height // 2, width // 2, count + 1
    return count


def check_levels(levels: int, height: int, width: int) -> None:
    """BtfclError unless a material of ``height`` x ``width`` texels has ``levels`` levels."""
    most = level_count(height, width)
    if not 0 <= levels <= most:
        raise BtfclError(f"a material of {width} x {height} texels has 0 to {most} mip levels "
                         f"(each halves both sides, which must stay whole), not {levels}")


def level_layout(layout: SlotLayout, level: int) -> SlotLayout:
    """The slot layout of mip level ``level``: the same atlas, each slot's sides halved
    ``level`` times."""
    return replace(layout, height=layout.height >> level, width=layout.width >> level)


def halve(array: np.ndarray) -> np.ndarray:
    """Area average (float64) of each 2 x 2 block of a slot array (layers, rows, cols,
    channels): the next level, blocks never straddling two slots since both sides are even."""
    layers, rows, cols, channels = array.shape
    blocks = array.astype(np.float64).reshape(layers, rows // 2, 2, cols // 2, 2, channels)
    return blocks.mean(axis=(2, 4))
