import numpy as np
import pytest

from btfcl.core.directions import (
    DirectionSet,
    angles_to_vectors,
    identify,
    named,
    ubo2003,
    ubo2014,
    unit_direction,
    vectors_to_angles,
)
from btfcl.core.errors import DirectionError


def test_ubo2003_rings_match_the_design():
    d = ubo2003()
    assert len(d) == 81
    thetas, counts = np.unique(d.theta_deg, return_counts=True)
    assert thetas.tolist() == [0, 15, 30, 45, 60, 75]
    assert counts.tolist() == [1, 6, 12, 18, 20, 24]
    ring = d.phi_deg[d.theta_deg == 60]
    np.testing.assert_allclose(ring, 360.0 * np.arange(20) / 20)


def test_ubo2014_rings_and_offsets():
    d = ubo2014()
    assert len(d) == 151
    thetas, counts = np.unique(d.theta_deg, return_counts=True)
    assert thetas.tolist() == [0, 11, 23.5, 30, 37.5, 45, 52.5, 60, 67.5, 75]
    assert counts.tolist() == [1, 6, 12, 12, 12, 18, 18, 24, 24, 24]
    assert d.phi_deg[d.theta_deg == 11][0] == 15.0
    assert d.phi_deg[d.theta_deg == 52.5][0] == 7.5
    assert d.phi_deg[d.theta_deg == 67.5][1] == pytest.approx(7.5 + 15.0)


def test_vectors_are_unit_and_round_trip(rng):
    theta = rng.uniform(0, 89, 200)
    phi = rng.uniform(0, 360, 200)
    v = angles_to_vectors(theta, phi)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, rtol=1e-12)
    t2, p2 = vectors_to_angles(v)
    np.testing.assert_allclose(t2, theta, atol=1e-9)
    np.testing.assert_allclose(p2, phi, atol=1e-7)
    d = DirectionSet(*vectors_to_angles(v * rng.uniform(0.5, 3.0, (200, 1))))
    np.testing.assert_allclose(d.vectors, v, atol=1e-9)


def test_local_frame_convention():
    v = angles_to_vectors(np.array([90.0, 90.0, 0.0]), np.array([0.0, 90.0, 123.0]))
    np.testing.assert_allclose(v, [[1, 0, 0], [0, 1, 0], [0, 0, 1]], atol=1e-15)
    assert DirectionSet([0.0], [123.0]).phi_deg[0] == 0.0


@pytest.mark.parametrize(
    ("theta", "phi", "message"),
    [
        ([10.0, 95.0], [0.0, 0.0], "outside the upper hemisphere"),
        ([10.0, 90.0], [0.0, 0.0], "outside the upper hemisphere"),
        ([-1.0], [0.0], "outside the upper hemisphere"),
        ([10.0, np.nan], [0.0, 0.0], "not finite"),
        ([10.0], [0.0, 1.0], "1 theta angles but 2 phi"),
        ([], [], "empty"),
    ],
)
def test_bad_angles_are_rejected(theta, phi, message):
    with pytest.raises(DirectionError, match=message):
        DirectionSet(theta, phi, "lights")


def test_find_and_unknown_direction():
    d = ubo2003()
    assert d.find(45.0, 20.0) == 1 + 6 + 12 + 1
    with pytest.raises(DirectionError, match="theta=44 phi=20 is not in the ubo2003 set"):
        d.find(44.0, 20.0)
    assert d.nearest([0, 0, 1]) == 0


def test_dict_round_trip_keeps_the_triangulation():
    d = ubo2014()
    e = DirectionSet.from_dict(d.to_dict())
    assert e.name == "ubo2014" and e.same_as(d)
    np.testing.assert_array_equal(e.triangulation.triangles, d.triangulation.triangles)
    with pytest.raises(DirectionError, match="lacks"):
        DirectionSet.from_dict({"phi_deg": [0.0]})


def test_identify_and_named():
    d = ubo2003()
    assert identify(d.theta_deg, d.phi_deg).name == "ubo2003"
    assert identify(d.theta_deg[::-1], d.phi_deg[::-1]).name == "custom"
    assert named("UBO2014").name == "ubo2014"
    with pytest.raises(DirectionError, match="unknown direction set 'ubo1999'"):
        named("ubo1999")


def test_sets_of_the_same_directions_share_one_triangulation():
    views, lights = ubo2003(), ubo2003()
    assert views.triangulation is lights.triangulation       # built (and its lookup) once
    other = DirectionSet(views.theta_deg[:-1], views.phi_deg[:-1], "other")
    assert other.triangulation is not views.triangulation
    assert len(other.triangulation.points) == len(views) - 1


def test_a_direction_is_made_unit_and_a_vector_without_one_refused():
    np.testing.assert_allclose(unit_direction([0, 3, 4], "view"), [0, 0.6, 0.8], rtol=1e-15)
    for vector, message in (((0, 0, 0), r"view \(0, 0, 0\) has no direction"),
                            ((0, np.nan, 1), "view must be 3 finite numbers"),
                            ((0, 1), "view must be 3 finite numbers")):
        with pytest.raises(DirectionError, match=message):
            unit_direction(vector, "view")
