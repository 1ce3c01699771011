"""NumPy float64 reference of ``runtime_glsl/btf_frame.glsl``: the uv transform a scene gives
a material (glTF's KHR_texture_transform) and the material's local frame on a mesh (x along
the material's u, y along its v, z the normal) from world-space normals and glTF /
MikkTSpace tangents (xyz along +u of the mesh's uv, w = +-1; bitangent
w * cross(normal, tangent)). Normals, tangents, uv and directions broadcast over leading
axes; a transform's scale, offset and rotation are one for all."""

from __future__ import annotations

import numpy as np


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sum(a * b, axis=-1, keepdims=True)


Pair = tuple[float, float]


def uv_transform(uv: np.ndarray, scale: Pair = (1.0, 1.0), offset: Pair = (0.0, 0.0),
                 rotation: float = 0.0) -> np.ndarray:
    """The material's uv (..., 2) from the mesh's ``uv`` (..., 2): scaled, rotated by
    ``rotation`` radians (u' = c u + s v, v' = -s u + c v), offset."""
    c, s = np.cos(rotation), np.sin(rotation)
    scaled = np.asarray(uv, np.float64) * np.asarray(scale, np.float64)
    turned = np.stack([c * scaled[..., 0] + s * scaled[..., 1],
                       c * scaled[..., 1] - s * scaled[..., 0]], axis=-1)
    return turned + np.asarray(offset, np.float64)


def local_frame(normal: np.ndarray, tangent: np.ndarray, scale: Pair = (1.0, 1.0),
                rotation: float = 0.0) -> np.ndarray:
    """The material's frame (..., 3, 3) in world space, columns x, y, z, from normals
    (..., 3) and tangents (..., 4) and the uv transform's ``scale`` and ``rotation``."""
    normal, tangent = np.asarray(normal, np.float64), np.asarray(tangent, np.float64)
    n = _unit(normal)
    t = _unit(tangent[..., :3] - n * _dot(n, tangent[..., :3]))
    b = tangent[..., 3:4] * np.cross(n, t)
    (sx, sy), c, s = scale, np.cos(rotation), np.sin(rotation)
    u_axis = _unit(t * (c / sx) + b * (s / sy))
    v_axis = t * (-s / sx) + b * (c / sy)
    v_axis = _unit(v_axis - u_axis * _dot(u_axis, v_axis))
    return np.stack([u_axis, v_axis, n], axis=-1)


def to_local(frame: np.ndarray, w: np.ndarray) -> np.ndarray:
    """World directions ``w`` (..., 3) in ``frame`` (..., 3, 3): (w.x, w.y, w.z)."""
    return np.einsum("...ij,...i->...j", frame, np.asarray(w, np.float64))
