"""Texel sources that give a fitter only what a scene uses: some measured directions, a lower
resolution (area-filtered, before fitting), luminance instead of colour. The input is read
in blocks of bounded size, so a large BTF is never held in memory whole."""

from __future__ import annotations

import numpy as np

from btfcl.core.btf import Btf
from btfcl.core.colorspace import luminance
from btfcl.core.directions import DirectionSet
from btfcl.core.resample import AreaFiltered


class SceneSource(AreaFiltered):
    """A BTF's texel source reduced to the given view and light indices, area-filtered to
    ``resolution`` (height, width), and optionally turned into luminance (R = G = B = Y)."""

    def __init__(self, btf: Btf, views: np.ndarray, lights: np.ndarray,
                 resolution: tuple[int, int], luminance: bool = False):
        self.views, self.lights = np.asarray(views), np.asarray(lights)
        self.luminance = luminance
        super().__init__(btf, resolution, self._part, (len(self.views), len(self.lights)))

    def _part(self, rows: slice, cols: slice) -> np.ndarray:
        """Source texels (rows, cols) at the kept directions, (v, l, h, w, 3) float32."""
        part = self.btf.read(rows, cols)[self.views][:, self.lights]
        if self.luminance:
            part = np.repeat(luminance(part), 3).reshape(part.shape)
        return part


def scene_btf(btf: Btf, views: DirectionSet, view_indices: np.ndarray, lights: DirectionSet,
              light_indices: np.ndarray, resolution: tuple[int, int],
              luminance: bool = False) -> Btf:
    """The part of ``btf`` a scene uses, as a BTF over the restricted direction sets."""
    source = SceneSource(btf, view_indices, light_indices, resolution, luminance)
    measured = max(float(btf.views.theta_deg.max()), float(btf.lights.theta_deg.max()))
    return Btf(source, views, lights, btf.value_scale,
               {**btf.provenance, "scene": {"resolution": list(resolution),
                                            "views": len(view_indices),
                                            "lights": len(light_indices),
                                            "colour": "luminance" if luminance else "rgb",
                                            "measured_theta_deg": measured}})
