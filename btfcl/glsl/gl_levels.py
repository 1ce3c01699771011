"""Mip levels for moderngl textures: moderngl 5 allocates and writes level 0 only, so the
levels of a model's textures (:mod:`btfcl.output.levels`) are uploaded with the OpenGL 3.3
calls themselves, loaded through the context's own function loader (glcontext's
``load_opengl_function``, held by moderngl 5.13 as ``ctx.mglo._context``). The same calls
write level 0 of signed normalised textures, which moderngl 5 allocates as unsigned
normalised ones (its "ni1" data go to an RGB8 texture, negative codes clamped to 0), and of
shared-exponent RGB (rgb9e5) textures, a format moderngl 5 does not have."""

from __future__ import annotations

import ctypes

import numpy as np

from btfcl.core.errors import BtfclError
from btfcl.core.precision import rgb9e5_words

GL_TEXTURE_2D, GL_TEXTURE_2D_ARRAY = 0x0DE1, 0x8C1A
GL_TEXTURE_MAX_LEVEL, GL_TEXTURE_MIN_FILTER = 0x813D, 0x2801
GL_NEAREST_MIPMAP_NEAREST = 0x2700
GL_UNPACK_ALIGNMENT = 0x0CF5
GL_TEXTURE_BINDING_2D, GL_TEXTURE_BINDING_2D_ARRAY = 0x8069, 0x8C1D
# (internal format, pixel format) per (numpy kind and size, channels); pixel types per kind
FORMATS = {
    ("f2", 1): (0x822D, 0x1903), ("f2", 2): (0x822F, 0x8227), ("f2", 3): (0x881B, 0x1907),
    ("f2", 4): (0x881A, 0x1908),
    ("f4", 1): (0x822E, 0x1903), ("f4", 2): (0x8230, 0x8227), ("f4", 3): (0x8815, 0x1907),
    ("f4", 4): (0x8814, 0x1908),
    ("u4", 1): (0x8236, 0x8D94), ("u4", 2): (0x823C, 0x8228), ("u4", 3): (0x8D71, 0x8D98),
    ("u4", 4): (0x8D70, 0x8D99),
    ("u2", 1): (0x8234, 0x8D94), ("u2", 2): (0x823A, 0x8228), ("u2", 3): (0x8D77, 0x8D98),
    ("u2", 4): (0x8D76, 0x8D99),
    # int8 data are signed normalised textures (snorm8): RGB8_SNORM, RGBA8_SNORM
    ("i1", 3): (0x8F96, 0x1907), ("i1", 4): (0x8F97, 0x1908),
}
TYPES = {"f2": 0x140B, "f4": 0x1406, "u4": 0x1405, "u2": 0x1403, "i1": 0x1400}
# precisions uploaded as packed words: (internal format, pixel format, pixel type, packing)
PACKED = {"rgb9e5": (0x8C3D, 0x1907, 0x8C3E, rgb9e5_words)}   # RGB9_E5, RGB, 5_9_9_9_REV

_uint, _int, _ptr = ctypes.c_uint, ctypes.c_int, ctypes.c_void_p
SIGNATURES = {
    "glBindTexture": (_uint, _uint),
    "glGetIntegerv": (_uint, ctypes.POINTER(_int)),
    "glPixelStorei": (_uint, _int),
    "glTexParameteri": (_uint, _uint, _int),
    "glTexImage2D": (_uint, _int, _int, _int, _int, _int, _uint, _uint, _ptr),
    "glTexImage3D": (_uint, _int, _int, _int, _int, _int, _int, _uint, _uint, _ptr),
}


def _functions(loader) -> dict:
    """The GL functions of SIGNATURES, from ``loader`` (glcontext's load_opengl_function)."""
    return {name: ctypes.CFUNCTYPE(None, *arguments)(loader(name))
            for name, arguments in SIGNATURES.items()}


def write_levels(ctx, texture, levels: list[np.ndarray], first: int = 1,
                 precision: str = "") -> None:
    """Upload ``levels`` (level ``first``, ``first`` + 1, ...; each (layers, rows, cols,
    channels) for a texture array, (1, rows, cols, channels) for a 2D texture) as the mip
    levels of the moderngl ``texture`` (the levels before ``first`` already written), in
    the format FORMATS gives their data type (PACKED's for a ``precision`` it lists), and
    sample it by nearest level."""
    loader = getattr(getattr(ctx.mglo, "_context", None), "load_opengl_function", None)
    if loader is None:
        raise BtfclError("this moderngl context has no OpenGL function loader to upload mip "
                         "levels with; install moderngl 5.13 or later")
    gl = _functions(loader)
    array = hasattr(texture, "layers")
    target = GL_TEXTURE_2D_ARRAY if array else GL_TEXTURE_2D
    binding = GL_TEXTURE_BINDING_2D_ARRAY if array else GL_TEXTURE_BINDING_2D
    previous = _int()
    gl["glGetIntegerv"](binding, ctypes.byref(previous))
    gl["glBindTexture"](target, texture.glo)
    gl["glPixelStorei"](GL_UNPACK_ALIGNMENT, 1)
    for level, data in enumerate(levels, start=first):
        if precision in PACKED:
            internal, pixel_format, pixel_type, pack = PACKED[precision]
            data = np.ascontiguousarray(pack(data))
        else:
            data = np.ascontiguousarray(data)
            kind = f"{data.dtype.kind}{data.dtype.itemsize}"
            (internal, pixel_format), pixel_type = FORMATS[kind, data.shape[-1]], TYPES[kind]
        layers, rows, cols, _ = data.shape
        pointer = data.ctypes.data_as(_ptr)
        if array:
            gl["glTexImage3D"](target, level, internal, cols, rows, layers, 0, pixel_format,
                               pixel_type, pointer)
        else:
            gl["glTexImage2D"](target, level, internal, cols, rows, 0, pixel_format,
                               pixel_type, pointer)
    gl["glTexParameteri"](target, GL_TEXTURE_MAX_LEVEL, first + len(levels) - 1)
    gl["glTexParameteri"](target, GL_TEXTURE_MIN_FILTER, GL_NEAREST_MIPMAP_NEAREST)
    gl["glBindTexture"](target, previous.value)
