import numpy as np
import pytest
from scipy.spatial import Delaunay

from btfcl.core.directions import DirectionSet, ubo2003, ubo2014
from btfcl.core.errors import DirectionError
from btfcl.core.interpolation import (
    LAST,
    MAX_CANDIDATES,
    CandidateLookup,
    Triangulation,
    lookup_cells,
    parabolic,
)
from tests.conftest import random_directions


def random_unit_vectors(rng, count):
    v = rng.normal(size=(count, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def sets(rng):
    return [ubo2003(), ubo2014(), random_directions(rng, 40)]


def test_weights_are_a_partition_of_unity(rng):
    queries = random_unit_vectors(rng, 3000)  # includes directions below the horizon
    for directions in sets(rng):
        idx, w = directions.triangulation.vertex_weights(queries)
        assert idx.shape == w.shape == (3000, 3)
        assert np.all(w >= 0)
        np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)
        assert idx.min() >= 0 and idx.max() < len(directions)


def test_measured_directions_are_reproduced_exactly(rng):
    for directions in sets(rng):
        idx, w = directions.triangulation.vertex_weights(directions.vectors)
        own = np.where(idx == np.arange(len(directions))[:, None], w, 0.0).sum(axis=1)
        np.testing.assert_allclose(own, 1.0, atol=1e-12)


def directions_between(rng, count, theta_min, theta_max):
    theta = np.radians(rng.uniform(theta_min, theta_max, count))
    phi = rng.uniform(0, 2 * np.pi, count)
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)],
                    axis=1)


def test_inside_the_hull_the_blend_reproduces_the_query(rng):
    """Barycentric weights are exact for any linear function of the projected point."""
    for directions in sets(rng):
        tri = directions.triangulation
        queries = directions_between(rng, 2000, 0.0, 80.0)
        p = parabolic(queries)
        inside = Delaunay(tri.points).find_simplex(p) >= 0   # independent oracle
        idx, w = tri.vertex_weights(queries)
        blended = np.einsum("mk,mkd->md", w, tri.points[idx])
        assert inside.sum() > 1000
        np.testing.assert_allclose(blended[inside], p[inside], atol=1e-12)


def test_outside_the_hull_the_nearest_hull_point_is_used(rng):
    tri = ubo2003().triangulation
    queries = directions_between(rng, 500, 76.0, 90.0)   # outside the theta = 75 ring
    p = parabolic(queries)
    idx, w = tri.vertex_weights(queries)
    blended = np.einsum("mk,mkd->md", w, tri.points[idx])
    edges = tri.hull_edges[0]
    a, b = tri.points[edges[:, 0]], tri.points[edges[:, 1]]
    t = np.linspace(0, 1, 401)
    boundary = (a[:, None] + t[None, :, None] * (b - a)[:, None]).reshape(-1, 2)
    dense = np.min(np.linalg.norm(p[:, None] - boundary[None], axis=2), axis=1)
    chosen = np.linalg.norm(p - blended, axis=1)
    assert np.all(chosen <= dense + 1e-12)
    assert np.all(chosen >= dense - 2e-3)   # the dense sampling is 1/400 of an edge apart
    assert np.all(np.count_nonzero(w > 0, axis=1) <= 2)


def test_straight_down_and_horizon_queries_are_finite():
    tri = ubo2014().triangulation
    _, w = tri.vertex_weights(np.array([[0, 0, -1.0], [1, 0, 0], [0, -1, 0]]))
    assert np.all(np.isfinite(w)) and np.allclose(w.sum(axis=1), 1)


def test_serialisation_round_trip_and_stored_triangles_are_kept(rng):
    d = ubo2014()
    tri = d.triangulation
    again = Triangulation.from_dict(tri.to_dict(), d.vectors)
    queries = random_unit_vectors(rng, 500)
    for a, b in zip(tri.vertex_weights(queries), again.vertex_weights(queries), strict=True):
        np.testing.assert_array_equal(a, b)
    # flip one interior edge: the stored triangulation must be used as stored
    stored = tri.to_dict()
    triangles = np.array(stored["triangles"])
    edges = {}
    for t, (i, j, k) in enumerate(triangles):
        for e in ((i, j), (j, k), (k, i)):
            edges.setdefault(tuple(sorted(e)), []).append(t)
    (u, v), (t1, t2) = next((e, ts) for e, ts in edges.items() if len(ts) == 2)
    o1 = next(x for x in triangles[t1] if x not in (u, v))
    o2 = next(x for x in triangles[t2] if x not in (u, v))
    flipped = triangles.copy()
    flipped[t1], flipped[t2] = (o1, o2, u), (o2, o1, v)
    stored["triangles"] = flipped.tolist()
    loaded = Triangulation.from_dict(stored, d.vectors)
    assert {tuple(sorted(t)) for t in loaded.triangles} == {tuple(sorted(t)) for t in flipped}


def test_mismatched_or_unknown_stored_triangulation_is_rejected():
    stored = ubo2003().triangulation.to_dict()
    with pytest.raises(DirectionError, match="does not match"):
        Triangulation.from_dict(stored, ubo2014().vectors)
    with pytest.raises(DirectionError, match="unknown triangulation projection"):
        Triangulation.from_dict({**stored, "projection": "stereographic"})
    with pytest.raises(DirectionError, match="out of range"):
        Triangulation(np.zeros((3, 2)), np.array([[0, 1, 5]]))


def test_duplicates_single_and_collinear_sets():
    base = ubo2003()
    theta = np.concatenate([base.theta_deg, base.theta_deg[[5]]])
    phi = np.concatenate([base.phi_deg, base.phi_deg[[5]]])
    dup = DirectionSet(theta, phi)
    idx, w = dup.triangulation.vertex_weights(dup.vectors[[81]])
    assert idx[0][np.argmax(w[0])] == 5 and w[0].max() == pytest.approx(1.0)

    single = DirectionSet([30.0], [10.0])
    idx, w = single.triangulation.vertex_weights(np.array([[0, 0, 1.0], [1, 0, 0]]))
    assert np.all(idx == 0) and np.allclose(w[:, 0], 1.0)

    with pytest.raises(DirectionError, match="collinear"):
        DirectionSet([10.0, 20.0, 30.0], [0.0, 0.0, 0.0]).triangulation  # noqa: B018
    with pytest.raises(DirectionError, match="2 distinct directions"):
        DirectionSet([10.0, 20.0], [0.0, 0.0]).triangulation  # noqa: B018


def test_lookup_cells_list_the_triangles_an_independent_point_location_finds(rng):
    """Every point of a cell inside the hull lies in one of the cell's candidates, by scipy's
    own point location; outside the hull the candidates are hull-edge triangles."""
    for directions in sets(rng):
        tri = directions.triangulation
        lookup = tri.lookup
        r = lookup.resolution
        points = rng.uniform(-1, 1, size=(200000, 2))
        cells = lookup_cells(points, r)
        found = Delaunay(tri.points[np.unique(tri.triangles)]).find_simplex(points) >= 0
        corners = tri.points[tri.triangles]
        held = np.zeros(len(points), bool)
        listed = np.zeros(len(points), np.int64)
        position = lookup.first[cells[:, 1], cells[:, 0]]
        going = np.ones(len(points), bool)
        while going.any():
            entry = lookup.entries[position[going]]
            a, b, c = (corners[entry & (LAST - 1)][:, k] for k in range(3))
            e1, e2, d = b - a, c - a, points[going] - a
            det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
            wb = (d[:, 0] * e2[:, 1] - d[:, 1] * e2[:, 0]) / det
            wc = (e1[:, 0] * d[:, 1] - e1[:, 1] * d[:, 0]) / det
            held[going] |= np.minimum(np.minimum(wb, wc), 1 - wb - wc) >= -1e-9
            listed[going] += 1
            position[going] += 1
            going[going] = (entry & LAST) == 0
        assert held[found].all()
        assert listed.max() <= lookup.longest <= MAX_CANDIDATES
        assert lookup.nbytes <= 64 * 2**10          # KiB, not the 1 MiB of 512^2 cells


def test_lookup_weights_equal_the_exact_weights(rng):
    """The lookup procedure is exact: the blend of the located point, for random queries
    over the sphere (below the horizon too), equals point location's to rounding."""
    for directions in sets(rng):
        tri = directions.triangulation
        queries = random_unit_vectors(rng, 20000)
        idx, w = tri.lookup_weights(queries)
        assert np.all(w >= -1e-12) and np.allclose(w.sum(axis=1), 1.0)
        exact_idx, exact_w = tri.vertex_weights(queries)
        blended = np.einsum("mk,mkd->md", w, tri.points[idx])
        exact = np.einsum("mk,mkd->md", exact_w, tri.points[exact_idx])
        np.testing.assert_allclose(blended, exact, atol=1e-12)
        # inside the hull both name the same directions with the same weights
        inside = exact_w.min(axis=1) > 1e-6
        assert inside.mean() > 0.2                  # about a quarter of the sphere
        order, exact_order = np.argsort(idx, axis=1), np.argsort(exact_idx, axis=1)
        np.testing.assert_array_equal(np.take_along_axis(idx, order, 1)[inside],
                                      np.take_along_axis(exact_idx, exact_order, 1)[inside])
        np.testing.assert_allclose(np.take_along_axis(w, order, 1)[inside],
                                   np.take_along_axis(exact_w, exact_order, 1)[inside],
                                   atol=1e-9)


def test_the_lookup_texture_round_trips_and_stays_16_bit(rng):
    for directions in sets(rng):
        lookup = directions.triangulation.lookup
        texture = lookup.texture()
        assert texture.dtype == np.uint16 and texture.shape[1] == lookup.resolution
        again = CandidateLookup.from_texture(texture)
        np.testing.assert_array_equal(again.first, lookup.first)
        np.testing.assert_array_equal(again.entries[: len(lookup.entries)], lookup.entries)


def separated_directions(rng, count: int, degrees: float = 2.0):
    """Random directions at least ``degrees`` apart: the lookup procedure resolves directions
    only to its cells (two random ones 0.07 degrees apart shared a cell, seed 307)."""
    for _ in range(100):          # 40 directions 2 degrees apart: about half the draws
        directions = random_directions(rng, count)
        cosines = directions.vectors @ directions.vectors.T
        np.fill_diagonal(cosines, -1.0)
        if cosines.max() < np.cos(np.radians(degrees)):
            return directions
    raise AssertionError(f"no {count} random directions {degrees} degrees apart in 100 draws")


def test_lookup_weights_reproduce_measured_directions(rng):
    for directions in [ubo2003(), ubo2014(), separated_directions(rng, 40)]:
        idx, w = directions.triangulation.lookup_weights(directions.vectors)
        own = np.where(idx == np.arange(len(directions))[:, None], w, 0.0).sum(axis=1)
        np.testing.assert_allclose(own, 1.0, atol=1e-9)
