"""Lights of a light list (``runtime_glsl/btf_lights.glsl`` and its NumPy reference): point
and directional lights with a colour and a strength, as the hosts sum them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from btfcl.core.errors import BtfclError


@dataclass(frozen=True)
class Light:
    """A point light at ``position`` (``kind="point"``; ``intensity`` its radiant intensity)
    or a directional light shining from direction ``position`` (``kind="directional"``;
    ``intensity`` its irradiance on a surface facing it), world space; ``color`` linear RGB,
    scaled by ``intensity``."""

    position: tuple[float, float, float]
    kind: str = "directional"
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    intensity: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in ("point", "directional"):
            raise BtfclError(f"unknown light kind {self.kind!r}; choose point or directional")
        if not np.all(np.isfinite([*self.position, *self.color, self.intensity])):
            raise BtfclError(f"a light's position, colour and intensity must be finite: {self}")
        if self.kind == "directional" and not np.any(self.position):
            raise BtfclError("a directional light needs a non-zero direction")

    @property
    def vector(self) -> tuple[float, float, float, float]:
        """The GLSL ``light``: xyz the position or direction, w 1 for a point light, 0 else."""
        return (*map(float, self.position), 1.0 if self.kind == "point" else 0.0)

    @property
    def rgb(self) -> tuple[float, float, float]:
        """The GLSL ``intensity``: colour times intensity."""
        return tuple(float(c) * float(self.intensity) for c in self.color)

    def direction(self, position: np.ndarray) -> np.ndarray:
        """Unit directions (..., 3) from surface points ``position`` (..., 3) to the light."""
        position = np.asarray(position, np.float64)
        w = np.asarray(self.position, np.float64)
        w = w - position if self.kind == "point" else np.broadcast_to(w, position.shape)
        return w / np.linalg.norm(w, axis=-1, keepdims=True)

    def irradiance(self, position: np.ndarray) -> np.ndarray:
        """RGB irradiance (..., 3) at ``position`` (..., 3) on a surface facing the light."""
        position = np.asarray(position, np.float64)
        rgb = np.broadcast_to(np.asarray(self.rgb), position.shape)
        if self.kind == "directional":
            return rgb.copy()
        to_light = np.asarray(self.position, np.float64) - position
        return rgb / np.sum(to_light * to_light, axis=-1, keepdims=True)
