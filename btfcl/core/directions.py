"""Sets of measured view or light directions in the texel's local frame.

Local frame (DESIGN.md): z along the surface normal, x along the texture's u axis, y along v;
directions point away from the surface; ``phi = atan2(y, x)`` in degrees in [0, 360).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property, lru_cache

import numpy as np

from btfcl.core.errors import DirectionError
from btfcl.core.interpolation import Triangulation

# (theta in degrees, azimuth count, azimuth offset in degrees) per ring.
UBO2003_RINGS = ((0.0, 1, 0.0), (15.0, 6, 0.0), (30.0, 12, 0.0), (45.0, 18, 0.0),
                 (60.0, 20, 0.0), (75.0, 24, 0.0))
UBO2014_RINGS = ((0.0, 1, 0.0), (11.0, 6, 15.0), (23.5, 12, 0.0), (30.0, 12, 15.0),
                 (37.5, 12, 0.0), (45.0, 18, 0.0), (52.5, 18, 7.5), (60.0, 24, 0.0),
                 (67.5, 24, 7.5), (75.0, 24, 0.0))


@lru_cache(maxsize=16)
def _triangulation(vectors: bytes) -> Triangulation:
    """The triangulation of unit vectors (the bytes of a float64 (N, 3) array), shared by
    the sets that hold them: a material's views and lights are often the same directions,
    and their lookup takes a third of a second to build."""
    return Triangulation.of_directions(np.frombuffer(vectors).reshape(-1, 3))


def angles_to_vectors(theta_deg: np.ndarray, phi_deg: np.ndarray) -> np.ndarray:
    """Unit vectors of shape (..., 3) from polar and azimuth angles in degrees."""
    theta = np.radians(np.asarray(theta_deg, dtype=np.float64))
    phi = np.radians(np.asarray(phi_deg, dtype=np.float64))
    sin_theta = np.sin(theta)
    return np.stack([sin_theta * np.cos(phi), sin_theta * np.sin(phi), np.cos(theta)], axis=-1)


def unit_direction(vector, name: str) -> np.ndarray:
    """``vector`` (3,) as a float64 unit vector; DirectionError unless it has 3 finite
    components and a length."""
    direction = np.asarray(vector, dtype=np.float64)
    if direction.shape != (3,) or not np.isfinite(direction).all():
        raise DirectionError(f"{name} must be 3 finite numbers, not {vector!r}")
    length = np.linalg.norm(direction)
    if length == 0:
        raise DirectionError(f"{name} {vector!r} has no direction (length 0)")
    return direction / length


def vectors_to_angles(vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(theta, phi) in degrees of vectors of shape (..., 3); phi in [0, 360), 0 at the pole."""
    v = np.asarray(vectors, dtype=np.float64)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    theta = np.degrees(np.arccos(np.clip(v[..., 2], -1.0, 1.0)))
    phi = np.degrees(np.arctan2(v[..., 1], v[..., 0])) % 360.0
    phi = np.where(np.hypot(v[..., 0], v[..., 1]) < 1e-12, 0.0, phi)
    return theta, phi


def _rings(rings: Sequence[tuple[float, int, float]]) -> tuple[np.ndarray, np.ndarray]:
    theta, phi = [], []
    for ring_theta, count, offset in rings:
        for k in range(count):
            theta.append(ring_theta)
            phi.append((offset + 360.0 * k / count) % 360.0)
    return np.array(theta), np.array(phi)


class DirectionSet:
    """An ordered set of unit directions on the upper hemisphere.

    Parameters
    ----------
    theta_deg, phi_deg : array_like of shape (N,)
        Polar angle from the normal, in [0, 90) degrees, and azimuth in degrees.
    name : str
        ``"ubo2003"``, ``"ubo2014"`` or a free label.
    triangulation : Triangulation, optional
        A stored interpolation structure (DESIGN.md); computed on first use when absent.
    """

    def __init__(self, theta_deg, phi_deg, name: str = "custom",
                 triangulation: Triangulation | None = None):
        theta = np.asarray(theta_deg, dtype=np.float64).reshape(-1)
        phi = np.asarray(phi_deg, dtype=np.float64).reshape(-1)
        if theta.shape != phi.shape:
            raise DirectionError(f"{name}: {theta.size} theta angles but {phi.size} phi angles")
        if theta.size == 0:
            raise DirectionError(f"{name}: the direction set is empty")
        bad = ~(np.isfinite(theta) & np.isfinite(phi))
        if bad.any():
            raise DirectionError(f"{name}: direction {int(np.argmax(bad))} is not finite")
        outside = (theta < 0.0) | (theta >= 90.0)
        if outside.any():
            i = int(np.argmax(outside))
            raise DirectionError(
                f"{name}: direction {i} has theta {theta[i]:g} degrees, outside the upper "
                "hemisphere [0, 90)"
            )
        self.theta_deg = theta
        self.phi_deg = np.where(theta == 0.0, 0.0, phi % 360.0)
        self.name = name
        for array in (self.theta_deg, self.phi_deg):
            array.setflags(write=False)
        if triangulation is not None:
            self.__dict__["triangulation"] = triangulation

    def __len__(self) -> int:
        return int(self.theta_deg.size)

    def __repr__(self) -> str:
        return f"DirectionSet({self.name!r}, {len(self)} directions)"

    @cached_property
    def vectors(self) -> np.ndarray:
        """Unit vectors, array of shape (N, 3), float64."""
        vectors = angles_to_vectors(self.theta_deg, self.phi_deg)
        vectors.setflags(write=False)
        return vectors

    @cached_property
    def triangulation(self) -> Triangulation:
        """Delaunay triangulation of the parabolic projection, computed once per set of
        directions (sets of the same directions share it).

        Raises DirectionError for sets that cannot be triangulated (2 distinct directions, or
        all on one line of the projection); such data can be stored but not interpolated.
        """
        try:
            return _triangulation(np.ascontiguousarray(self.vectors, np.float64).tobytes())
        except DirectionError as error:
            raise DirectionError(f"{self.name} directions: {error}") from None

    def same_as(self, other: DirectionSet, tol_deg: float = 1e-3) -> bool:
        """True when both sets hold the same directions in the same order."""
        if len(self) != len(other):
            return False
        cos_angle = np.sum(self.vectors * other.vectors, axis=1)
        return bool(np.all(cos_angle >= np.cos(np.radians(tol_deg))))

    def find(self, theta_deg: float, phi_deg: float, tol_deg: float = 0.01) -> int:
        """Index of the direction within ``tol_deg`` of (theta, phi); DirectionError if none."""
        if not (np.isfinite(theta_deg) and np.isfinite(phi_deg)):
            raise DirectionError(f"direction theta={theta_deg} phi={phi_deg} is not finite")
        query = angles_to_vectors(theta_deg, phi_deg)
        cos_angle = self.vectors @ query
        index = int(np.argmax(cos_angle))
        if cos_angle[index] < np.cos(np.radians(tol_deg)):
            raise DirectionError(
                f"direction theta={theta_deg:g} phi={phi_deg:g} is not in the {self.name} set "
                f"(nearest: theta={self.theta_deg[index]:g} phi={self.phi_deg[index]:g})"
            )
        return index

    def nearest(self, vector) -> int:
        """Index of the measured direction closest to a unit vector of shape (3,)."""
        return int(np.argmax(self.vectors @ np.asarray(vector, dtype=np.float64)))

    def to_dict(self) -> dict:
        """JSON-ready description, with the triangulation when the set has one."""
        description = {
            "name": self.name,
            "theta_deg": self.theta_deg.tolist(),
            "phi_deg": self.phi_deg.tolist(),
        }
        try:
            description["triangulation"] = self.triangulation.to_dict()
        except DirectionError:
            pass   # stored without; interpolating over this set raises the error
        return description

    @classmethod
    def from_dict(cls, data: dict) -> DirectionSet:
        """Inverse of :meth:`to_dict`; a stored triangulation is used, never recomputed."""
        try:
            theta, phi = data["theta_deg"], data["phi_deg"]
        except (KeyError, TypeError) as error:
            raise DirectionError(f"direction set description lacks {error}") from None
        stored = data.get("triangulation")
        directions = cls(theta, phi, str(data.get("name", "custom")))
        if stored is not None:
            tri = Triangulation.from_dict(stored, directions.vectors)
            directions.__dict__["triangulation"] = tri
        return directions


def ubo2003() -> DirectionSet:
    """The 81 directions of the Bonn UBO2003 and ATRIUM databases (views and lights alike)."""
    theta, phi = _rings(UBO2003_RINGS)
    return DirectionSet(theta, phi, "ubo2003")


def ubo2014() -> DirectionSet:
    """The 151 directions of the Bonn UBO2014 dome."""
    theta, phi = _rings(UBO2014_RINGS)
    return DirectionSet(theta, phi, "ubo2014")


def identify(theta_deg, phi_deg) -> DirectionSet:
    """A direction set named ``ubo2003`` or ``ubo2014`` when the angles are that set in its
    order, else a ``custom`` one."""
    candidate = DirectionSet(theta_deg, phi_deg, "custom")
    for known in (ubo2003(), ubo2014()):
        if candidate.same_as(known):
            return known
    return candidate


def named(name: str) -> DirectionSet:
    """``"ubo2003"`` or ``"ubo2014"``; DirectionError naming the choices otherwise."""
    sets = {"ubo2003": ubo2003, "ubo2014": ubo2014}
    try:
        return sets[name.lower()]()
    except KeyError:
        raise DirectionError(
            f"unknown direction set {name!r}; choose one of {', '.join(sets)}"
        ) from None
