"""The measured directions a scene can reach, and direction sets restricted to them.

A scene direction is blended from the three measured directions of its triangle (DESIGN.md,
"Directions"), so the measured directions a scene *uses* are the vertices of every triangle a
direction it produces can fall in, by the exact and by the lookup procedure alike. Keeping
those directions and the triangles among them interpolates every reachable direction exactly
as the full set does; the rest need not be fitted or exported.
"""

from __future__ import annotations

import numpy as np

from btfcl.core.directions import DirectionSet, angles_to_vectors
from btfcl.core.interpolation import Triangulation, parabolic
from btfcl.scene.manifest import Directions

CONE_SAMPLES = 8192      # directions sampled over a cone's cap (and 1024 on its rim)


def cone_samples(cone_deg: float, axis: tuple[float, float]) -> np.ndarray:
    """Unit directions (N, 3) covering a cone of half-angle ``cone_deg`` around ``axis``
    (theta, phi degrees) evenly by area, its rim included; only those above the horizon."""
    half = np.radians(min(cone_deg, 180.0))
    i = np.arange(CONE_SAMPLES) + 0.5
    cos_polar = 1.0 - (1.0 - np.cos(half)) * i / CONE_SAMPLES       # uniform in the cap area
    azimuth = np.pi * (3.0 - np.sqrt(5.0)) * i                      # golden-angle spiral
    rim = np.linspace(0.0, 2.0 * np.pi, 1024, endpoint=False)
    cos_polar = np.concatenate([cos_polar, np.full(rim.size, np.cos(half))])
    azimuth = np.concatenate([azimuth, rim])
    sin_polar = np.sqrt(np.clip(1.0 - cos_polar**2, 0.0, None))
    local = np.stack([sin_polar * np.cos(azimuth), sin_polar * np.sin(azimuth), cos_polar], -1)
    # rotate the z axis onto the cone's axis
    z = angles_to_vectors(np.array([axis[0]]), np.array([axis[1]]))[0]
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    samples = local @ np.stack([x, y, z])
    return samples[samples[:, 2] > 1e-6]


def scene_directions(usage: Directions) -> np.ndarray | None:
    """Unit directions (N, 3) standing for what the scene produces; None for all."""
    if usage.kind == "all":
        return None
    if usage.kind == "fixed":
        theta, phi = np.array(usage.fixed, dtype=np.float64).T
        return angles_to_vectors(theta, phi)
    return cone_samples(usage.cone_deg, usage.axis)


def used_indices(directions: DirectionSet, usage: Directions) -> np.ndarray:
    """Sorted indices of the measured directions a scene's directions are blended from: the
    vertices of the triangles the runtime's lookup finds (the exact triangles; of the two
    around a direction on an edge, the one the lookup takes)."""
    queries = scene_directions(usage)
    if queries is None:
        return np.arange(len(directions))
    vertices, _ = directions.triangulation.lookup_weights(queries)
    return np.unique(vertices)


def restricted(directions: DirectionSet, keep: np.ndarray) -> DirectionSet:
    """The directions ``keep`` (sorted indices) of a set, triangulated by the full set's
    triangles among them, so directions within those triangles interpolate as before."""
    keep = np.asarray(keep, dtype=np.int64)
    if len(keep) == len(directions):
        return directions
    tri = directions.triangulation
    new_index = np.full(len(directions), -1, dtype=np.int64)
    new_index[keep] = np.arange(len(keep))
    inside = np.all(new_index[tri.triangles] >= 0, axis=1)
    triangles = new_index[tri.triangles[inside]]
    vectors = directions.vectors[keep]
    return DirectionSet(directions.theta_deg[keep], directions.phi_deg[keep],
                        f"{directions.name}-subset",
                        Triangulation(parabolic(vectors), triangles))
