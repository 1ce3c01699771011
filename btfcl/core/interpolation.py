"""Barycentric interpolation between measured directions (DESIGN.md, "Directions").

Directions are projected onto the parabolic disc ``(x, y) / (1 + z)``, the projected points are
triangulated once (Delaunay), and a query direction is blended from the three vertices of the
triangle that contains its projection. A query outside the convex hull uses the nearest point
of the hull. Directions below the horizon are projected onto the horizon circle first.

Two procedures give the weights. :meth:`Triangulation.locate` is exact. The *lookup*
procedure, :meth:`Triangulation.lookup_weights`, is what the decoder and the GLSL runtime
share: a lookup texture over the disc gives a triangle per cell (the triangle containing the
cell centre; outside the hull, the triangle of the hull edge nearest to it), and the query is
blended at the closest point of that triangle. Both agree wherever the cell's triangle contains
the query; elsewhere they differ by less than a cell (2 / LOOKUP_RESOLUTION on the disc).
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
from scipy.spatial import Delaunay, QhullError

from btfcl.core.errors import DirectionError

LOOKUP_RESOLUTION = 512
_INSIDE_TOLERANCE = 1e-9
_QUERY_CHUNK = 4096


def parabolic(vectors: np.ndarray) -> np.ndarray:
    """Parabolic projection (x, y) / (1 + z) of unit vectors, shape (..., 3) -> (..., 2).

    The upper hemisphere maps onto the unit disc. Vectors with z < 0 are replaced by their
    horizontal part, normalised (radius 1); straight down maps to (1, 0).
    """
    v = np.asarray(vectors, dtype=np.float64)
    xy = v[..., :2]
    z = v[..., 2:3]
    horizontal = np.linalg.norm(xy, axis=-1, keepdims=True)
    safe = np.where(horizontal > 0, horizontal, 1.0)
    horizon = np.where(horizontal > 0, xy / safe, np.array([1.0, 0.0]))
    return np.where(z >= 0, xy / (1.0 + np.maximum(z, 0.0)), horizon)


def _grid(points: np.ndarray, resolution: int) -> np.ndarray:
    """Points (..., 2) of [-1, 1]^2 in the units of an R x R grid over it."""
    return (points + 1.0) * 0.5 * resolution


def lookup_cells(points: np.ndarray, resolution: int) -> np.ndarray:
    """(column, row) of the cell of an R x R grid over [-1, 1]^2 holding each of points
    (M, 2), clamped to the grid: shape (M, 2) (``btf_direction_triangle`` in GLSL)."""
    return np.clip(np.floor(_grid(points, resolution)).astype(np.int64), 0, resolution - 1)


def cell_centres(cells: np.ndarray, resolution: int) -> np.ndarray:
    """The points on the disc at the centres of cells (..., 2) given as (column, row)."""
    return (cells + 0.5) / resolution * 2.0 - 1.0


def _barycentric(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Barycentric weights (..., 3) of points (..., 2) in triangles (..., 3, 2), broadcast."""
    a, b, c = corners[..., 0, :], corners[..., 1, :], corners[..., 2, :]
    e1, e2, d = b - a, c - a, points - a
    det = e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0]
    wb = (d[..., 0] * e2[..., 1] - d[..., 1] * e2[..., 0]) / det
    wc = (e1[..., 0] * d[..., 1] - e1[..., 1] * d[..., 0]) / det
    return np.stack([1.0 - wb - wc, wb, wc], axis=-1)


class Triangulation:
    """Triangles over the parabolic projection of a direction set.

    Parameters
    ----------
    points : ndarray of shape (N, 2)
        Parabolic coordinates of the N directions.
    triangles : ndarray of shape (T, 3)
        Counter-clockwise vertex indices into the direction set. Duplicated directions are
        represented by their first occurrence. A set with a single distinct direction has one
        degenerate triangle ``(i, i, i)``.
    """

    def __init__(self, points: np.ndarray, triangles: np.ndarray):
        self.points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        self.triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        if self.triangles.size == 0:
            raise DirectionError("a triangulation needs at least one triangle")
        if self.triangles.min() < 0 or self.triangles.max() >= len(self.points):
            raise DirectionError(
                f"triangle vertex index out of range 0..{len(self.points) - 1}"
            )
        self.degenerate = bool(np.all(self.triangles == self.triangles[:, :1]))
        if not self.degenerate:
            self._orient()
        for array in (self.points, self.triangles):
            array.setflags(write=False)

    def _orient(self) -> None:
        corners = self.points[self.triangles]
        e1, e2 = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
        det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        if np.any(np.abs(det) < 1e-14):
            raise DirectionError("the triangulation has a triangle of zero area")
        clockwise = det < 0
        self.triangles[clockwise] = self.triangles[clockwise][:, [0, 2, 1]]

    @classmethod
    def of_directions(cls, vectors: np.ndarray) -> Triangulation:
        """Delaunay triangulation of the parabolic projection of unit vectors (N, 3)."""
        points = parabolic(vectors)
        _, first = np.unique(np.round(points, 12), axis=0, return_index=True)
        unique_ids = np.sort(first)
        if unique_ids.size == 1:
            return cls(points, np.array([[unique_ids[0]] * 3]))
        if unique_ids.size < 3:
            raise DirectionError(
                f"{unique_ids.size} distinct directions cannot be triangulated; need 1 or >= 3"
            )
        try:
            delaunay = Delaunay(points[unique_ids])
        except QhullError:
            raise DirectionError(
                "the directions are collinear in the parabolic projection and cannot be "
                "triangulated"
            ) from None
        return cls(points, unique_ids[delaunay.simplices])

    def to_dict(self) -> dict:
        """JSON-ready form: projection name, points and triangles."""
        return {
            "projection": "parabolic",
            "points": self.points.tolist(),
            "triangles": self.triangles.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict, vectors: np.ndarray | None = None) -> Triangulation:
        """Inverse of :meth:`to_dict`; checks the points against ``vectors`` when given."""
        if data.get("projection") != "parabolic":
            raise DirectionError(
                f"unknown triangulation projection {data.get('projection')!r}; expected "
                "'parabolic'"
            )
        points = np.asarray(data["points"], dtype=np.float64)
        if vectors is not None:
            expected = parabolic(vectors)
            if points.shape != expected.shape or not np.allclose(points, expected, atol=1e-6):
                raise DirectionError("the stored triangulation does not match its directions")
        return cls(points, np.asarray(data["triangles"]))

    @cached_property
    def hull_edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Boundary of the hull: edges (E, 2) in one triangle only, its id (E,) and column (E,).

        Edge ``e`` runs from vertex ``col[e]`` to vertex ``col[e] + 1 (mod 3)`` of its triangle.
        """
        n = len(self.triangles)
        edges = np.concatenate(
            [self.triangles[:, [0, 1]], self.triangles[:, [1, 2]], self.triangles[:, [2, 0]]]
        )
        owner = np.tile(np.arange(n), 3)
        column = np.repeat(np.arange(3), n)
        _, inverse, counts = np.unique(
            np.sort(edges, axis=1), axis=0, return_inverse=True, return_counts=True
        )
        boundary = counts[inverse.reshape(-1)] == 1
        return edges[boundary], owner[boundary], column[boundary]

    @cached_property
    def lookup(self) -> np.ndarray:
        """Triangle id, shape (R, R), of each cell of a grid over [-1, 1]^2.

        Row index follows y, column index follows x. A cell holds the triangle containing its
        centre, or outside the hull the triangle owning the hull edge nearest to the centre.
        """
        r = LOOKUP_RESOLUTION
        if self.degenerate:
            return np.zeros((r, r), dtype=np.int64)
        lookup = np.full((r, r), -1, dtype=np.int64)
        corners = self.points[self.triangles]
        # the cells each triangle's bounding box touches, tested at their centres
        low = lookup_cells(corners.min(axis=1), r)
        high = np.clip(np.ceil(_grid(corners.max(axis=1), r)).astype(np.int64), 0, r - 1)
        for t in range(len(corners)):
            cols = np.arange(low[t, 0], high[t, 0] + 1)
            rows = np.arange(low[t, 1], high[t, 1] + 1)
            grid = np.stack(np.meshgrid(cols, rows), axis=-1)
            w = _barycentric(cell_centres(grid, r), corners[t])
            inside = w.min(axis=-1) >= -_INSIDE_TOLERANCE
            block = lookup[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
            block[inside] = t
        outside = np.argwhere(lookup < 0)
        if len(outside):
            centres = cell_centres(outside[:, ::-1], r)
            lookup[outside[:, 0], outside[:, 1]] = self._nearest_on_hull(centres)[0]
        lookup.setflags(write=False)
        return lookup

    def _cells(self, points: np.ndarray) -> np.ndarray:
        """Lookup-texture triangle of points (M, 2) on the disc (nearest-cell sampling)."""
        cells = lookup_cells(points, LOOKUP_RESOLUTION)
        return self.lookup[cells[:, 1], cells[:, 0]]

    def _contains(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Containing triangle (or -1) and weights of points (M, 2), testing every triangle."""
        corners = self.points[self.triangles]
        ids = np.full(len(points), -1, dtype=np.int64)
        weights = np.zeros((len(points), 3))
        for start in range(0, len(points), _QUERY_CHUNK):
            chunk = slice(start, start + _QUERY_CHUNK)
            w = _barycentric(points[chunk, None, :], corners[None])
            worst = w.min(axis=2)
            best = worst.argmax(axis=1)
            rows = np.arange(len(best))
            inside = worst[rows, best] >= -_INSIDE_TOLERANCE
            ids[chunk] = np.where(inside, best, -1)
            weights[chunk] = w[rows, best]
        return ids, weights

    def _nearest_on_hull(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Triangle and weights of the hull point nearest to each of points (M, 2)."""
        edges, owner, column = self.hull_edges
        a, b = self.points[edges[:, 0]], self.points[edges[:, 1]]
        ab = b - a
        ids = np.zeros(len(points), dtype=np.int64)
        weights = np.zeros((len(points), 3))
        for start in range(0, len(points), _QUERY_CHUNK):
            chunk = slice(start, start + _QUERY_CHUNK)
            offset = points[chunk, None, :] - a[None]
            t = np.clip(np.sum(offset * ab, axis=2) / np.sum(ab * ab, axis=1), 0.0, 1.0)
            distance = np.sum((offset - t[..., None] * ab) ** 2, axis=2)
            edge = np.argmin(distance, axis=1)
            rows = np.arange(len(edge))
            t_edge = t[rows, edge]
            ids[chunk] = owner[edge]
            w = np.zeros((len(edge), 3))
            w[rows, column[edge]] = 1.0 - t_edge
            w[rows, (column[edge] + 1) % 3] = t_edge
            weights[chunk] = w
        return ids, weights

    def locate(self, vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Triangle ids (M,) and barycentric weights (M, 3) for query directions (M, 3).

        Weights are non-negative, sum to 1, and are ordered like ``triangles[ids]``.
        """
        points = parabolic(np.asarray(vectors, dtype=np.float64).reshape(-1, 3))
        if self.degenerate:
            weights = np.zeros((len(points), 3))
            weights[:, 0] = 1.0
            return np.zeros(len(points), dtype=np.int64), weights
        ids = self._cells(points)
        weights = _barycentric(points, self.points[self.triangles[ids]])
        missed = weights.min(axis=1) < -_INSIDE_TOLERANCE
        if missed.any():
            ids[missed], weights[missed] = self._contains(points[missed])
        outside = ids < 0
        if outside.any():
            ids[outside], weights[outside] = self._nearest_on_hull(points[outside])
        weights = np.clip(weights, 0.0, None)
        return ids, weights / weights.sum(axis=1, keepdims=True)

    def vertex_weights(self, vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Direction indices (M, 3) and their weights (M, 3) for query directions (M, 3)."""
        ids, weights = self.locate(vectors)
        return self.triangles[ids], weights

    def lookup_weights(self, vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The lookup procedure shared with the GLSL runtime (module docstring).

        Returns direction indices (M, 3) and weights (M, 3): non-negative, summing to 1.
        """
        return lookup_weights(self.lookup, self.points[self.triangles], self.triangles,
                              vectors)


def lookup_weights(lookup: np.ndarray, corners: np.ndarray, vertices: np.ndarray,
                   vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Blend weights by the lookup procedure, from its stored tables.

    Parameters
    ----------
    lookup : ndarray of shape (R, R)
        Triangle id per cell of [-1, 1]^2 on the parabolic disc (row = y, column = x).
    corners : ndarray of shape (T, 3, 2)
        The triangles' vertices on the disc.
    vertices : ndarray of shape (T, 3)
        Their direction indices.
    vectors : ndarray of shape (M, 3)
        Query directions.

    Returns
    -------
    Direction indices (M, 3) and weights (M, 3), non-negative and summing to 1; a degenerate
    triangle (a set of one direction) gives (1, 0, 0), as in ``btf_directions.glsl``.
    """
    points = parabolic(np.asarray(vectors, dtype=np.float64).reshape(-1, 3))
    cells = lookup_cells(points, lookup.shape[0])
    ids = lookup[cells[:, 1], cells[:, 0]].astype(np.int64)
    chosen = np.asarray(corners, dtype=np.float64)[ids]
    e1, e2 = chosen[:, 1] - chosen[:, 0], chosen[:, 2] - chosen[:, 0]
    degenerate = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]) < 1e-12
    weights = np.zeros((len(points), 3))
    weights[degenerate, 0] = 1.0
    valid = ~degenerate
    weights[valid] = _barycentric(points[valid], chosen[valid])
    outside = valid & (weights.min(axis=1) < 0.0)
    if outside.any():
        weights[outside] = _closest_point_weights(points[outside], chosen[outside])
    return np.asarray(vertices)[ids], weights


def _closest_point_weights(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Barycentric weights (M, 3) of the point of each triangle (M, 3, 2) closest to points
    (M, 2) that lie outside it: the nearest of the three edge projections."""
    best = np.full(len(points), np.inf)
    weights = np.zeros((len(points), 3))
    rows = np.arange(len(points))
    for i in range(3):
        j = (i + 1) % 3
        a, b = corners[:, i], corners[:, j]
        ab = b - a
        t = np.clip(np.sum((points - a) * ab, axis=1) / np.sum(ab * ab, axis=1), 0.0, 1.0)
        distance = np.sum((a + t[:, None] * ab - points) ** 2, axis=1)
        closer = distance < best
        best = np.where(closer, distance, best)
        w = np.zeros((len(points), 3))
        w[rows, i] = 1.0 - t
        w[rows, j] = t
        weights[closer] = w[closer]
    return weights
