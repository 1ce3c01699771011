"""Per-view PCA: the OpenCL fit against the float64 SVD reference, export and decoding."""

import numpy as np
import pytest

from btfcl import Btf
from btfcl.directions import DirectionSet
from btfcl.errors import BtfclError
from btfcl.models import load_model, pca, pca_reference
from btfcl.models.output import write_model
from btfcl.textures import SlotLayout
from tests.conftest import random_directions


def low_rank_btf(rng, views=5, lights=9, height=7, width=11, rank=3, noise=1e-3) -> Btf:
    """Per view: a mean image plus ``rank`` light-dependent terms plus a little noise."""
    texels = height * width * 3
    data = np.empty((views, lights, texels))
    for v in range(views):
        mean = rng.uniform(0.2, 1.0, texels)
        terms = rng.normal(size=(rank, texels)) * np.array([0.5, 0.2, 0.05][:rank])[:, None]
        data[v] = mean + rng.normal(size=(lights, rank)) @ terms
    data += rng.normal(0, noise, data.shape)
    return Btf.from_array(data.reshape(views, lights, height, width, 3),
                          random_directions(rng, views, "views"),
                          random_directions(rng, lights, "lights"))


def reference_eps(btf: Btf, components: int) -> np.ndarray:
    data = btf.to_array().astype(np.float64)
    model = pca_reference.reconstruct(*pca_reference.fit(data, components), data.shape)
    return np.linalg.norm(model - data, axis=-1).mean(axis=(0, 1))


@pytest.mark.parametrize("components", [1, 3, 5])
def test_fit_reaches_the_svd_optimum(rng, components):
    btf = low_rank_btf(rng)
    output = pca.fit(btf, components, precision="float", tile_shape=(3, 4))
    eps = output.manifest["fit"]["as_float"]["eps_avg"]
    optimum = reference_eps(btf, components).mean()
    # components carrying signal (rank 3) match the float64 optimum to 1e-4; components in
    # the noise floor (1e-6 of the leading eigenvalue) are perturbed by float32 products,
    # costing up to 0.5% here, within the 1% that the PCA's accuracy goal allows (eps is not
    # the quantity the SVD minimises, so it may also come out slightly lower)
    tolerance = 1e-4 if components <= 3 else 1e-2
    assert eps == pytest.approx(optimum, rel=tolerance)


def test_decoded_output_equals_the_reference_model(rng, tmp_path):
    btf = low_rank_btf(rng, rank=2)
    write_model(pca.fit(btf, 2, precision="float"), tmp_path / "pca")
    model = load_model(tmp_path / "pca")
    data = btf.to_array().astype(np.float64)
    expected = pca_reference.reconstruct(*pca_reference.fit(data, 2), data.shape)
    decoded = model.measured(slice(0, 7), slice(0, 11))
    np.testing.assert_allclose(decoded, expected, atol=2e-5 * np.abs(data).max())
    tile = model.measured(slice(2, 5), slice(3, 10))
    np.testing.assert_array_equal(tile, decoded[:, :, 2:5, 3:10])


def test_results_do_not_depend_on_the_tile_size(rng):
    btf = low_rank_btf(rng, height=13, width=6)
    a = pca.fit(btf, 3, precision="float", tile_shape=(1, 1))
    b = pca.fit(btf, 3, precision="float", tile_shape=(13, 6))
    # the Gram matrices' float32 partial sums are grouped by tile: 1e-4 relative
    for key in ("eps_avg", "eps_max", "rmse"):
        assert a.manifest["fit"][key] == pytest.approx(b.manifest["fit"][key], rel=1e-4)
    np.testing.assert_allclose(a.textures["eigen"].arrays[0].astype(np.float32),
                               b.textures["eigen"].arrays[0].astype(np.float32),
                               rtol=2e-3, atol=1e-4)


def test_half_precision_is_chosen_when_it_costs_under_one_percent(rng, tmp_path):
    btf = low_rank_btf(rng, noise=1e-2)
    auto = pca.fit(btf, 2)
    assert auto.manifest["fit"]["precision"] == "half"
    assert auto.manifest["fit"]["as_half"]["eps_avg"] <= \
        1.01 * auto.manifest["fit"]["as_float"]["eps_avg"]
    # an almost exact model: half rounding would dominate the error, so float is kept
    exact = pca.fit(low_rank_btf(rng, rank=2, noise=0.0), 2)
    assert exact.manifest["fit"]["precision"] == "float"
    write_model(auto, tmp_path / "half")
    from btfcl.metrics import evaluate

    report = evaluate(load_model(tmp_path / "half").btf(), btf, ciede2000=False)
    assert report.eps_avg == pytest.approx(auto.manifest["fit"]["eps_avg"], rel=1e-4)


def test_render_interpolates_between_measured_directions(rng, tmp_path):
    btf = low_rank_btf(rng)
    write_model(pca.fit(btf, 3), tmp_path / "m")
    model = load_model(tmp_path / "m")
    measured = model.measured(slice(0, 7), slice(0, 11))
    v, li = 2, 4
    np.testing.assert_allclose(model.render(model.views.vectors[v], model.lights.vectors[li]),
                               measured[v, li], atol=1e-9)
    view, light = np.array([0.3, -0.2, 0.93]), np.array([-0.5, 0.1, 0.86])
    view, light = view / np.linalg.norm(view), light / np.linalg.norm(light)
    vi, vw = model.views.triangulation.lookup_weights(view[None])
    lj, lw = model.lights.triangulation.lookup_weights(light[None])
    expected = sum(vw[0, a] * lw[0, b] * measured[vi[0, a], lj[0, b]]
                   for a in range(3) for b in range(3))
    np.testing.assert_allclose(model.render(view, light), expected, atol=1e-9)
    assert np.all(model.render(view, np.array([0.0, 0.6, -0.8])) == 0)


def test_paper_storage_counts_and_layout():
    assert pca.storage(16, 81, 81, 256, 256)["paper_values_per_texel"] == 3888
    layout = SlotLayout.plan(81 * 17, 256, 256, 3)
    assert layout.arrays == 1 and layout.layers <= 256
    assert layout.layer_shape[0] <= 1024 and layout.layer_shape[1] <= 1024


def test_bad_parameters(rng):
    btf = low_rank_btf(rng)
    with pytest.raises(BtfclError, match="between 1 and the 9 lights"):
        pca.fit(btf, 10)
    with pytest.raises(BtfclError, match="precision must be"):
        pca.fit(btf, 2, precision="double")
    one = Btf.from_array(np.ones((1, 3, 2, 2, 3)), DirectionSet([0], [0]),
                         DirectionSet([0, 30, 30], [0, 0, 90]))
    output = pca.fit(one, 1)
    assert output.manifest["fit"]["eps_max"] < 1e-6
