"""The OpenCL renderer against its NumPy float64 reference, and the materials' character."""

import numpy as np
import pytest

from btfcl.core.directions import DirectionSet, ubo2003, ubo2014
from btfcl.core.errors import BtfclError
from btfcl.synth.materials import material_maps, material_names
from btfcl.synth.reference import grid_sample, render_texels
from btfcl.synth.render import synthesize

# float32 kernel against the float64 reference: |kernel - reference| <= RTOL |ref| + ATOL
RTOL, ATOL = 5e-3, 5e-4


def some_directions(rng, count):
    d = ubo2003()
    pick = rng.choice(len(d), count, replace=False)
    return DirectionSet(d.theta_deg[pick], d.phi_deg[pick])


@pytest.mark.parametrize("name", material_names())
def test_kernel_matches_the_float64_reference(rng, name, device):
    size = int(rng.integers(13, 40))
    views, lights = some_directions(rng, 6), some_directions(rng, 7)
    seed = int(rng.integers(0, 1000))
    data = synthesize(name, size, views, lights, seed=seed, device=device).to_array()
    rows, cols = rng.integers(0, size, 25), rng.integers(0, size, 25)
    expected = render_texels(material_maps(name, seed), size, views, lights, rows, cols)
    got = data[:, :, rows, cols]
    assert np.all(np.abs(got - expected) <= RTOL * np.abs(expected) + ATOL)


def test_same_seed_same_data_other_seed_other_data():
    views = ubo2003()
    a = synthesize("leather", 12, views, seed=3).to_array()
    b = synthesize("leather", 12, views, seed=3).to_array()
    c = synthesize("leather", 12, views, seed=4).to_array()
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).mean() > 1e-3


def test_values_are_finite_non_negative_and_include_the_cosine():
    d = ubo2014()
    btf = synthesize("fabric", 8, d, d)
    data = btf.to_array()
    assert data.shape == (151, 151, 8, 8, 3)
    assert np.all(np.isfinite(data)) and data.min() >= 0
    # the light cosine is included: mean brightness falls with the light's polar angle
    by_ring = [data[:, d.theta_deg == t].mean() for t in np.unique(d.theta_deg)]
    assert by_ring[0] > by_ring[-1] * 2


def test_materials_differ_in_character():
    d = ubo2003()
    peak, contrast = {}, {}
    for name in material_names():
        y = synthesize(name, 24, d, d).to_array() @ np.array([0.2126, 0.7152, 0.0722])
        # highlights: a texel's brightest sample against its mean over all (v, l)
        peak[name] = float(np.median(y.max(axis=(0, 1)) / y.mean(axis=(0, 1))))
        # shadows: spread over texels seen from above under grazing (75 degree) lights
        grazing = y[d.find(0, 0)][d.theta_deg == 75]
        contrast[name] = float(np.mean(grazing.std(axis=(1, 2)) / grazing.mean(axis=(1, 2))))
    assert peak["metal"] > 5 * peak["fabric"]          # near-specular highlights
    assert peak["leather"] > 5 * peak["stone"]         # glossy, not matte
    assert contrast["stone"] > contrast["fabric"] > 3 * contrast["metal"]   # relief depth


def test_maps_are_periodic_and_in_range():
    for name in material_names():
        maps = material_maps(name, seed=7)
        assert 0 <= maps.height.min() and maps.height.max() <= maps.relief + 1e-12
        edge = np.array([[0.0, 0.3], [1.0, 0.3]])   # u = 0 and u = 1 are the same point
        a, b = grid_sample(maps.height, edge)
        assert a == pytest.approx(b)


def test_bad_arguments():
    with pytest.raises(BtfclError, match="unknown material 'velvet'"):
        material_maps("velvet")
    with pytest.raises(BtfclError, match="size must be between"):
        synthesize("stone", 0)
