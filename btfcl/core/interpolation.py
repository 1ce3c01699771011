"""Barycentric interpolation between measured directions (DESIGN.md, "Directions").

Directions are projected onto the parabolic disc ``(x, y) / (1 + z)``, the projected points are
triangulated once (Delaunay), and a query direction is blended from the three vertices of the
triangle that contains its projection. A query outside the convex hull uses the nearest point
of the hull. Directions below the horizon are projected onto the horizon circle first.

Two procedures give the same weights. :meth:`Triangulation.locate` tests every triangle. The
*lookup* procedure, :meth:`Triangulation.lookup_weights`, is what the decoder and the GLSL
runtime share (:class:`CandidateLookup`): a grid over the disc lists per cell the triangles
that can be nearest to a point in it; the query takes the first candidate that contains it,
or else the candidate whose closest point is nearest. Both give the containing triangle inside
the hull and the nearest hull point outside it, exactly at every grid resolution; the
resolution only trades the grid's bytes against the candidates a cell lists.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from btfcl.core.errors import DirectionError

MAX_CANDIDATES = 64         # triangles a lookup cell may list (btf_directions.glsl's loop)
CANDIDATES = 8              # the lists' length sought, unless a vertex has more triangles
RESOLUTIONS = tuple(2 ** k for k in range(8))   # grid sides tried, 1 to 128 cells
LAST = 0x8000               # flag of a cell's last candidate in the lookup texture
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


def lookup_cells(points: np.ndarray, resolution: int) -> np.ndarray:
    """(column, row) of the cell of an R x R grid over [-1, 1]^2 holding each of points
    (M, 2), clamped to the grid: shape (M, 2) (as ``btf_direction_triangle`` in GLSL)."""
    cells = np.floor((points + 1.0) * 0.5 * resolution).astype(np.int64)
    return np.clip(cells, 0, resolution - 1)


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
        # imported here: scipy.spatial takes a third of a second to import, which every
        # btfcl process would pay, and only a triangulation needs it
        from scipy.spatial import Delaunay, QhullError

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
    def lookup(self) -> CandidateLookup:
        """The candidate lookup of the fewest bytes whose cells list at most CANDIDATES
        triangles, or as many as a vertex has where that is more (every cell around the
        vertex lists them all, at any resolution); where no grid side in RESOLUTIONS keeps
        to that, the one with the shortest lists (:class:`CandidateLookup`)."""
        corners = self.points[self.triangles]
        if self.degenerate:
            return CandidateLookup(1, np.zeros((1, 1), np.int64), np.full(1, LAST, np.int64))
        if len(self.triangles) >= LAST:
            raise DirectionError(f"{len(self.triangles)} triangles: the lookup texture holds "
                                 f"ids below {LAST}")
        target = max(CANDIDATES, int(np.bincount(self.triangles.ravel()).max()))

        def worse(lookup: CandidateLookup) -> tuple[int, int]:
            return max(lookup.longest, target), lookup.nbytes

        best = None
        for resolution in RESOLUTIONS:
            if best is not None and best.longest <= target and \
                    2 * resolution ** 2 >= best.nbytes:
                break              # the grid alone would outweigh the best lookup so far
            lookup = CandidateLookup.build(corners, resolution)
            if best is None or worse(lookup) < worse(best):
                best = lookup
        if best.longest > MAX_CANDIDATES:
            raise DirectionError(f"the triangulation's lookup cells list {best.longest} "
                                 f"triangles at {best.resolution} cells a side, more than the "
                                 f"{MAX_CANDIDATES} the runtime takes")
        return best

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
        ids, weights = self._contains(points)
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


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z of the cross product of 2-vectors (..., 2), broadcast."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of points (..., 2) to the segments a-b (..., 2), broadcast."""
    ab = b - a
    t = np.sum((points - a) * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), 1e-300)
    return np.sqrt(np.sum((a + np.clip(t, 0.0, 1.0)[..., None] * ab - points) ** 2, axis=-1))


def _point_triangle_distance(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Distance of points (..., 2) to the triangles (..., 3, 2), broadcast; 0 inside."""
    a, b, c = corners[..., 0, :], corners[..., 1, :], corners[..., 2, :]
    sides = [_cross(v - u, points - u) for u, v in ((a, b), (b, c), (c, a))]
    inside = np.all([side >= 0 for side in sides], axis=0) | \
        np.all([side <= 0 for side in sides], axis=0)
    edges = np.minimum(np.minimum(_segment_distance(points, a, b),
                                  _segment_distance(points, b, c)), _segment_distance(points, c, a))
    return np.where(inside, 0.0, edges)


def _overlaps(low: np.ndarray, high: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Whether boxes [low, high] (N, 2) and triangles (T, 3, 2) overlap: (N, T), by the
    separating axes x, y and the triangles' edge normals."""
    v = corners[None]
    result = ((v[..., 0].max(2) >= low[:, None, 0]) & (v[..., 0].min(2) <= high[:, None, 0])
              & (v[..., 1].max(2) >= low[:, None, 1]) & (v[..., 1].min(2) <= high[:, None, 1]))
    box = np.stack([low, np.stack([high[:, 0], low[:, 1]], -1), high,
                    np.stack([low[:, 0], high[:, 1]], -1)], axis=1)          # (N, 4, 2)
    for i in range(3):
        a, b, c = corners[:, i], corners[:, (i + 1) % 3], corners[:, (i + 2) % 3]
        normal = np.stack([a[:, 1] - b[:, 1], b[:, 0] - a[:, 0]], axis=-1)   # (T, 2)
        side = np.sum(normal * (c - a), axis=-1)                             # triangle's side
        along = np.einsum("nkd,td->ntk", box, normal) - np.sum(normal * a, axis=-1)[:, None]
        result &= ~np.where(side >= 0, along.max(axis=2) < 0, along.min(axis=2) > 0)
    return result


@dataclass(frozen=True)
class CandidateLookup:
    """The lookup grid: R x R cells over [-1, 1]^2 of the parabolic disc (row = y, column =
    x), each listing the triangles that can be nearest to one of its points, nearest to the
    cell's centre first.

    ``first`` (R, R): the index in ``entries`` of each cell's first candidate; ``entries``
    (K,): triangle ids, LAST added to the last of each cell's list. Cells with equal lists
    share them. Cell C lists every triangle within min over triangles T of (the largest
    distance from C to T) of C, which holds each point's nearest triangle; a cell inside the
    hull lists the triangles it overlaps.
    """

    resolution: int
    first: np.ndarray
    entries: np.ndarray

    @classmethod
    def build(cls, corners: np.ndarray, resolution: int) -> CandidateLookup:
        """The lookup of triangles ``corners`` (T, 3, 2) at ``resolution`` cells a side."""
        lists: dict[tuple[int, ...], int] = {}
        entries: list[int] = []
        first = np.zeros(resolution * resolution, np.int64)
        side = 2.0 / resolution
        # distances of the grid's (R + 1)^2 corner points to every triangle, shared by cells
        ticks = np.arange(resolution + 1) * side - 1.0
        grid = np.stack(np.meshgrid(ticks, ticks), axis=-1).reshape(-1, 2)    # row = y
        grid_distance = np.concatenate([
            _point_triangle_distance(grid[i:i + 1024, None], corners[None])
            for i in range(0, len(grid), 1024)])                              # ((R+1)^2, T)
        cells = np.arange(resolution * resolution)
        for start in range(0, len(cells), 256):
            rows, cols = np.divmod(cells[start:start + 256], resolution)
            low = np.stack([cols, rows], axis=-1) * side - 1.0
            high = low + side
            at = rows * (resolution + 1) + cols
            corner_distance = grid_distance[np.stack([at, at + 1, at + resolution + 2,
                                                      at + resolution + 1], axis=1)]
            vertex_gap = np.maximum(np.maximum(low[:, None, None] - corners[None],
                                               corners[None] - high[:, None, None]), 0.0)
            distance = np.minimum(corner_distance.min(axis=1),
                                  np.sqrt(np.sum(vertex_gap ** 2, axis=-1)).min(axis=2))
            distance[_overlaps(low, high, corners)] = 0.0
            farthest = corner_distance.max(axis=1)                           # (n, T)
            inside = corner_distance.min(axis=2).max(axis=1) == 0.0          # in the hull
            bound = np.where(inside, 0.0, farthest.min(axis=1))
            centre = _point_triangle_distance((low + high)[:, None] / 2, corners[None])
            for k, cell in enumerate(range(start, start + len(rows))):
                listed = np.nonzero(distance[k] <= bound[k] + 1e-12)[0]
                key = tuple(listed[np.lexsort((listed, centre[k, listed]))].tolist())
                if key not in lists:
                    lists[key] = len(entries)
                    entries += [*key[:-1], key[-1] | LAST]
                first[cell] = lists[key]
        return cls(resolution, first.reshape(resolution, resolution),
                   np.array(entries, np.int64))

    @property
    def longest(self) -> int:
        """Candidates of the longest list."""
        ends = np.nonzero(self.entries & LAST)[0]
        return int(np.diff(ends, prepend=-1).max())

    def texture(self) -> np.ndarray:
        """The lookup texture (rows, R): rows 0 to R - 1 ``first``, then ``entries`` row by
        row, uint16 where every value fits (uint32 otherwise)."""
        r = self.resolution
        flat = np.zeros(r * (r + -(-len(self.entries) // r)), np.int64)
        flat[: r * r] = self.first.ravel()
        flat[r * r: r * r + len(self.entries)] = self.entries
        return flat.reshape(-1, r).astype(np.uint16 if flat.max() < 2**16 else np.uint32)

    @property
    def nbytes(self) -> int:
        return self.texture().nbytes

    @classmethod
    def from_texture(cls, texture: np.ndarray) -> CandidateLookup:
        """Inverse of :meth:`texture` (trailing zero entries are kept; they are never read)."""
        r = texture.shape[1]
        values = texture.astype(np.int64)
        return cls(r, values[:r], values[r:].ravel())


def lookup_weights(lookup: CandidateLookup, corners: np.ndarray, vertices: np.ndarray,
                   vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Blend weights by the lookup procedure (``btf_direction_triangle`` in GLSL): the first
    of the query's cell's candidates that contains it, or the candidate whose closest point
    is nearest (the first on ties).

    Parameters
    ----------
    lookup : CandidateLookup
        The candidate lists of the cells of [-1, 1]^2 on the parabolic disc.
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
    corners = np.asarray(corners, dtype=np.float64)
    cells = lookup_cells(points, lookup.resolution)
    entry = lookup.first[cells[:, 1], cells[:, 0]]
    ids = np.zeros(len(points), np.int64)
    weights = np.zeros((len(points), 3))
    best = np.full(len(points), np.inf)
    active = np.arange(len(points))
    for step in range(MAX_CANDIDATES):
        listed = lookup.entries[entry[active] + step]
        triangle = listed & (LAST - 1)
        chosen = corners[triangle]
        e1, e2 = chosen[:, 1] - chosen[:, 0], chosen[:, 2] - chosen[:, 0]
        degenerate = np.abs(_cross(e1, e2)) < 1e-12
        w = np.zeros((len(active), 3))
        w[degenerate, 0] = 1.0
        w[~degenerate] = _barycentric(points[active][~degenerate], chosen[~degenerate])
        distance = np.zeros(len(active))
        outside = ~degenerate & (w.min(axis=1) < 0.0)
        if outside.any():
            w[outside] = _closest_point_weights(points[active][outside], chosen[outside])
            nearest = np.einsum("mk,mkd->md", w[outside], chosen[outside])
            distance[outside] = np.sum((nearest - points[active][outside]) ** 2, axis=1)
        better = distance < best[active]
        ids[active[better]], weights[active[better]] = triangle[better], w[better]
        best[active[better]] = distance[better]
        active = active[(best[active] > 0.0) & (listed & LAST == 0)]
        if not len(active):
            break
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
