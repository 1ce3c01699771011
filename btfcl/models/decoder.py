"""The reference decoders' shared part: a fitted model read back from its output folder,
evaluated at measured direction pairs or, blended with the lookup procedure, at any
directions."""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path

import numpy as np
import numpy.typing as npt

from btfcl.core.btf import Btf
from btfcl.core.directions import DirectionSet, unit_direction
from btfcl.core.interpolation import CandidateLookup, lookup_weights
from btfcl.output.model import TextureSet, direction_texture_names


def computing_dtype(out: np.ndarray) -> type[np.floating]:
    """The precision a decoder computes in to fill ``out``: float32 for a float32 array
    (every read of :meth:`FittedModel.btf`, which ``btfcl eval`` compares with float32 data:
    float32 products are as exact as those), float64 for every other."""
    return np.float32 if out.dtype == np.float32 else np.float64


class FittedModel(ABC):
    """A model read back from its output folder: the NumPy reference decoder.

    Values are computed from the exported (quantized) textures and returned in float64,
    unless the caller asks for float32 (``measured``, and every read of :meth:`btf`): then
    PCA and LPCA compute in float32 (:func:`computing_dtype`).
    """

    def __init__(self, path: Path, manifest: dict, textures: dict[str, TextureSet]):
        self.path = path
        self.manifest = manifest
        self.textures = textures
        self.views = DirectionSet.from_dict(manifest["views"])
        self.lights = DirectionSet.from_dict(manifest["lights"])
        self._lookups: dict[str, tuple[CandidateLookup, np.ndarray, np.ndarray]] = {}
        self.height = int(manifest["height"])
        self.width = int(manifest["width"])
        self.parameters = manifest["parameters"]

    def lookup(self, name: str) -> tuple[CandidateLookup, np.ndarray, np.ndarray]:
        """(lookup, corners (T, 3, 2), vertices (T, 3)) of the ``views`` or ``lights``:
        from the output's lookup textures, or for an output that leaves them out (its
        runtime never looks them up) from the stored triangulation."""
        if name not in self._lookups:
            if direction_texture_names(name)[0] in self.textures:
                self._lookups[name] = _stored_lookup(self.textures, name)
            else:
                tri = getattr(self, name).triangulation
                self._lookups[name] = (tri.lookup, tri.points[tri.triangles], tri.triangles)
        return self._lookups[name]

    @abstractmethod
    def decode(self, rows: slice, cols: slice, views: np.ndarray, lights: np.ndarray,
               out: np.ndarray | None = None) -> np.ndarray:
        """Values at measured index pairs (views[p], lights[p]): shape (P, h, w, 3), computed
        in float64, or in float32 where ``out`` is float32 and the decoder says so
        (:func:`computing_dtype`), and written into ``out`` where given (any float dtype)."""

    def measured(self, rows: slice, cols: slice, dtype: npt.DTypeLike = np.float64
                 ) -> np.ndarray:
        """Values at every measured (view, light) pair: shape (V, L, h, w, 3), stored as
        ``dtype``."""
        nv, nl = len(self.views), len(self.lights)
        v, li = np.meshgrid(np.arange(nv), np.arange(nl), indexing="ij")
        out = np.empty((nv * nl, rows.stop - rows.start, cols.stop - cols.start, 3), dtype)
        decoded = self.decode(rows, cols, v.ravel(), li.ravel(), out)
        if decoded is not out:                     # a decoder that returns its own array
            out[...] = decoded
        return out.reshape(nv, nl, *out.shape[1:])

    def render(self, view, light, rows: slice | None = None,
               cols: slice | None = None) -> np.ndarray:
        """BTF(x, v, l) for any view and light direction (3,) (made unit): shape (h, w, 3).

        Blends the model's outputs at the 3 x 3 neighbouring measured pairs with weights
        w_v w_l from the lookup procedure on the output's stored lookup textures, exactly as
        the GLSL runtime does (:func:`btfcl.core.interpolation.lookup_weights`); a light at or
        below the horizon gives 0.
        """
        rows = rows or slice(0, self.height)
        cols = cols or slice(0, self.width)
        view, light = unit_direction(view, "view"), unit_direction(light, "light")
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
                   provenance={"format": "model", "model": self.manifest["model"],
                               "path": str(self.path)})


def _stored_lookup(textures: dict[str, TextureSet],
                   name: str) -> tuple[CandidateLookup, np.ndarray, np.ndarray]:
    """(lookup, corners (T, 3, 2), vertices (T, 3)) from an output's textures."""
    lookup_name, triangles_name = direction_texture_names(name)
    lookup = CandidateLookup.from_texture(textures[lookup_name].arrays[0][0, :, :, 0])
    table = textures[triangles_name]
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
        return self.model.measured(rows, cols, np.float32)
