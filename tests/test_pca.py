"""Per-view PCA: the OpenCL fit against the float64 SVD reference, export and decoding."""

import numpy as np
import pytest

from btfcl import Btf
from btfcl.core.directions import DirectionSet
from btfcl.core.errors import BtfclError
from btfcl.models import fit_model, get_spec, load_model, pca, pca_reference
from btfcl.output.model import write_model
from btfcl.output.textures import SlotLayout, TableLayout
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
    output = fit_model("pca", btf, components=components, precision="float", tile_shape=(3, 4))
    eps = output.manifest["fit"]["as_float"]["eps_avg"]
    optimum = reference_eps(btf, components).mean()
    # components carrying signal (rank 3) match the float64 optimum to 1e-4; components in
    # the noise floor (1e-6 of the leading eigenvalue) are perturbed by float32 products,
    # costing up to 0.5% here, within the 1% that the PCA's accuracy goal allows (eps is not
    # the quantity the SVD minimises, so it may also come out lower: 1.1% seen)
    tolerance = 1e-4 if components <= 3 else 1e-2
    assert optimum * (1 - 3 * tolerance) <= eps <= optimum * (1 + tolerance)


def test_decoded_output_equals_the_reference_model(rng, tmp_path):
    btf = low_rank_btf(rng, rank=2)
    write_model(fit_model("pca", btf, components=2, precision="float"), tmp_path / "pca")
    model = load_model(tmp_path / "pca")
    data = btf.to_array().astype(np.float64)
    expected = pca_reference.reconstruct(*pca_reference.fit(data, 2), data.shape)
    decoded = model.measured(slice(0, 7), slice(0, 11))
    np.testing.assert_allclose(decoded, expected, atol=2e-5 * np.abs(data).max())
    tile = model.measured(slice(2, 5), slice(3, 10))
    np.testing.assert_array_equal(tile, decoded[:, :, 2:5, 3:10])


@pytest.mark.parametrize("cores", [2, 3])
def test_views_decoded_on_every_core_equal_one_at_a_time(rng, tmp_path, monkeypatch, cores):
    from btfcl.core import threads

    btf = low_rank_btf(rng, rank=2)
    write_model(fit_model("pca", btf, components=2), tmp_path / "pca")
    model = load_model(tmp_path / "pca")
    alone = model.measured(slice(0, 7), slice(1, 11))
    # every decode split into slabs of views, one per core, side by side
    monkeypatch.setattr(threads, "PARALLEL_BYTES", 0)
    monkeypatch.setattr(threads, "usable_cores", lambda: cores)
    parts = []

    def recorded(work, length, *args, **kwargs):
        return threads.on_every_core(lambda part: (parts.append(part), work(part))[1],
                                     length, *args, **kwargs)

    monkeypatch.setattr(pca, "on_every_core", recorded)
    np.testing.assert_array_equal(model.measured(slice(0, 7), slice(1, 11)), alone)
    assert len(parts) == cores


def test_results_do_not_depend_on_the_tile_size(rng):
    btf = low_rank_btf(rng, height=13, width=6)
    a = fit_model("pca", btf, components=3, precision="float", tile_shape=(1, 1))
    b = fit_model("pca", btf, components=3, precision="float", tile_shape=(13, 6))
    # the Gram matrices' float32 partial sums are grouped by tile: 1e-4 relative
    for key in ("eps_avg", "eps_max", "rmse"):
        assert a.manifest["fit"][key] == pytest.approx(b.manifest["fit"][key], rel=1e-4)
    np.testing.assert_allclose(a.textures["eigen"].arrays[0].astype(np.float32),
                               b.textures["eigen"].arrays[0].astype(np.float32),
                               rtol=2e-3, atol=1e-4)


def test_auto_takes_the_fewest_bytes_that_cost_under_one_percent(rng, tmp_path):
    btf = low_rank_btf(rng, noise=1e-2)
    auto = fit_model("pca", btf, components=2)
    fit = auto.manifest["fit"]
    within = {kind: fit[f"as_{kind}"]["eps_avg"] <= 1.01 * fit["as_float"]["eps_avg"]
              for kind in ("snorm8", "half")}
    assert within["half"]               # this noise hides half rounding; 8-bit codes not always
    assert fit["precision"] == ("snorm8" if within["snorm8"] else "half")
    # an almost exact model: half rounding would dominate the error, so float is kept
    exact = fit_model("pca", low_rank_btf(rng, rank=2, noise=0.0), components=2)
    assert exact.manifest["fit"]["precision"] == "float"
    write_model(auto, tmp_path / "half")
    from btfcl.core.metrics import evaluate

    report = evaluate(load_model(tmp_path / "half").btf(), btf, ciede2000=False)
    assert report.eps_avg == pytest.approx(auto.manifest["fit"]["eps_avg"], rel=1e-4)


def inside_a_triangle(rng, triangulation) -> np.ndarray:
    """A unit direction whose parabolic projection has weights >= 0.1 in some triangle."""
    corners = triangulation.points[triangulation.triangles[
        rng.integers(len(triangulation.triangles))]]
    p = (0.1 + 0.7 * rng.dirichlet(np.ones(3))) @ corners
    r2 = p @ p                                        # invert (x, y) / (1 + z)
    return np.array([2 * p[0], 2 * p[1], 1 - r2]) / (1 + r2)


def test_render_interpolates_between_measured_directions(rng, tmp_path):
    btf = low_rank_btf(rng)
    write_model(fit_model("pca", btf, components=3), tmp_path / "m")
    model = load_model(tmp_path / "m")
    measured = model.measured(slice(0, 7), slice(0, 11))
    v, li = 2, 4
    # at a measured pair the blend is that pair, up to the stored float32 vertex coordinates
    # (weights of ~1e-7 on its neighbours), the same bound as inside a triangle below
    np.testing.assert_allclose(model.render(model.views.vectors[v], model.lights.vectors[li]),
                               measured[v, li], atol=1e-5)
    # directions inside a triangle (barycentric weights >= 0.1): the blend is the exact
    # barycentric one, up to the stored float32 vertex coordinates
    for _ in range(5):
        view, light = (inside_a_triangle(rng, d.triangulation)
                       for d in (model.views, model.lights))
        vi, vw = model.views.triangulation.vertex_weights(view[None])
        lj, lw = model.lights.triangulation.vertex_weights(light[None])
        expected = sum(vw[0, a] * lw[0, b] * measured[vi[0, a], lj[0, b]]
                       for a in range(3) for b in range(3))
        np.testing.assert_allclose(model.render(view, light), expected, atol=1e-5)
    assert np.all(model.render(view, np.array([0.0, 0.6, -0.8])) == 0)


def test_paper_storage_counts_and_layout():
    counts = get_spec("pca").storage({"components": 16}, (81, 81, 256, 256, 3))
    assert counts["paper_values_per_texel"] == 3888
    layout = SlotLayout.plan(81 * 17, 256, 256, 3)
    assert layout.arrays == 1 and layout.layers <= 256
    assert layout.layer_shape[0] <= 1024 and layout.layer_shape[1] <= 1024


@pytest.mark.parametrize("entries", [1, 7, 1024, 1025, 210_000, 1_048_576, 1_679_616,
                                     5_000_001])
def test_tables_pad_less_than_a_row_per_layer(entries, rng):
    layout = TableLayout.plan(entries, 3)
    capacity = layout.layers * layout.rows * layout.width
    assert entries <= capacity < entries + layout.layers * layout.width
    assert layout.width <= 1024 and layout.rows <= 1024 and layout.layers <= 256
    values = rng.normal(size=(entries, 3))
    np.testing.assert_array_equal(layout.unpack(layout.pack(values, "float")),
                                  values.astype(np.float32))


def test_slots_round_trip_across_arrays(monkeypatch, rng):
    import btfcl.output.textures as textures

    monkeypatch.setattr(textures, "MAX_LAYERS", 3)   # force several arrays
    layout = SlotLayout.plan(50, 300, 200, 3)
    assert layout.arrays >= 2 and layout.tiles_x * layout.width <= 1024
    arrays = layout.allocate("float")
    assert [a.shape for a in arrays] == [layout.array_shape(i) for i in range(layout.arrays)]
    images = rng.normal(size=(50, 300, 200, 3)).astype(np.float32)
    for s in range(50):
        layout.put(arrays, s, slice(0, 300), slice(0, 200), images[s])
    for s in range(50):
        np.testing.assert_array_equal(layout.get(arrays, s, slice(10, 20), slice(5, 9)),
                                      images[s, 10:20, 5:9])
    locations = {layout.location(s) for s in range(50)}
    assert len(locations) == 50                        # no two slots overlap
    with pytest.raises(textures.LayoutError, match="more than 4 arrays"):
        SlotLayout.plan(15 * 3 * 4 + 1, 300, 200, 3)   # 15 tiles x 3 layers x 4 arrays


def test_bad_parameters(rng):
    btf = low_rank_btf(rng)
    with pytest.raises(BtfclError, match="10 PCA components, but the data has 9 measured lights"):
        fit_model("pca", btf, components=10)
    with pytest.raises(BtfclError, match="precision must be"):
        fit_model("pca", btf, components=2, precision="double")
    one = Btf.from_array(np.ones((1, 3, 2, 2, 3)), DirectionSet([0], [0]),
                         DirectionSet([0, 30, 30], [0, 0, 90]))
    output = fit_model("pca", one, components=1)
    assert output.manifest["fit"]["eps_max"] < 1e-6


def test_projection_kernel_matches_numpy_including_half_and_8_bit_rounding(rng, device):
    """pca_project against NumPy: the mean images and Eigen-Textures, and errors with float,
    half-rounded and 8-bit textures (the kernel's float16 rounding must equal numpy's,
    subnormals included; its 8-bit codes btfcl.core.precision.snorm_codes of its own mean
    and Eigen-Textures, values beyond the scale clamped)."""
    from btfcl.compute.gemm import Gemm
    from btfcl.core.precision import snorm_codes, snorm_values

    nv, nl, n, c = 3, 7, 24, 5
    scale = 10.0 ** rng.uniform(-6, 3, (nv, nl, 3, n))      # subnormal to large halves
    planar = (rng.normal(size=(nv, nl, 3, n)) * scale).astype(np.float32)
    basis = np.stack([np.linalg.qr(rng.normal(size=(nl, c)))[0] for _ in range(nv)])
    x = planar.astype(np.float64)
    mean = x.mean(axis=1)
    expected = np.einsum("vlc,vlkn->vckn", basis, x - mean[:, None])
    # 8-bit scales: the largest |value| of each slot, halved for some (those clamp), and a 0
    scales = np.concatenate([np.abs(mean).max(axis=(1, 2))[:, None],
                             np.abs(expected).max(axis=(2, 3))], axis=1)
    scales *= rng.choice([1.0, 0.5], size=scales.shape)
    scales[0, 2] = 0.0
    slots, residuals = pca._Projection(Gemm(device), c, basis, scales)(planar)
    assert slots.shape == (nv, c + 1, 3, n)
    np.testing.assert_allclose(slots[:, 0], mean, rtol=1e-5, atol=1e-6 * np.abs(x).max())
    textures = slots[:, 1:]
    np.testing.assert_allclose(textures, expected, rtol=1e-4, atol=1e-4 * np.abs(x).max())
    computed = textures.astype(np.float64)
    eight = (snorm_values(snorm_codes(slots[:, 0], scales[:, :1, None])) * scales[:, :1, None],
             snorm_values(snorm_codes(textures, scales[:, 1:, None, None]))
             * scales[:, 1:, None, None])
    for kind, (m, e) in {"float": (mean, computed),
                         "half": (mean.astype(np.float32).astype(np.float16),
                                  textures.astype(np.float16)),
                         "snorm8": eight}.items():
        model = m.astype(np.float64)[:, None] + np.einsum("vlc,vckn->vlkn", basis,
                                                          e.astype(np.float64))
        error = np.sqrt(np.sum((model - x) ** 2, axis=2))   # (V, L, n)
        eps, squared = residuals[kind]
        np.testing.assert_allclose(eps, error.sum(axis=(0, 1)), rtol=2e-3,
                                   atol=1e-5 * np.abs(x).max())
        np.testing.assert_allclose(squared, (error ** 2).sum(axis=(0, 1)), rtol=4e-3,
                                   atol=1e-7 * np.abs(x).max() ** 2)


def test_8_bit_textures_decode_as_the_fit_measured(rng, tmp_path):
    """snorm8: codes of at most 127 in size, the decoder's eps (the weight table carrying
    each slot's scale) equal to the fit's, above float's but within 2x of it on this
    low-rank material (+25% here: its noise is small beside the steps of 127 codes). Equal
    to 1e-6: the exported codes are the ones the kernel measured; a single code rounded the
    other way at a tie moves eps by about 1e-4 here (seen up to 2e-7 over 200 seeds)."""
    from btfcl.core.metrics import evaluate

    btf = low_rank_btf(rng, noise=1e-2)
    output = fit_model("pca", btf, components=3, precision="snorm8")
    fit = output.manifest["fit"]
    assert fit["precision"] == "snorm8" and output.textures["eigen"].arrays[0].dtype == np.int8
    assert np.abs(output.textures["eigen"].arrays[0]).max() <= 127
    assert fit["as_float"]["eps_avg"] < fit["eps_avg"] < 2 * fit["as_float"]["eps_avg"]
    write_model(output, tmp_path / "m")
    report = evaluate(load_model(tmp_path / "m").btf(), btf, ciede2000=False)
    assert report.eps_avg == pytest.approx(fit["eps_avg"], rel=1e-6)
    with pytest.raises(BtfclError, match="stores rgb9e5, half, float textures, not snorm8"):
        fit_model("laf", btf, lobes=1, iterations=2, precision="snorm8")
    with pytest.raises(BtfclError, match="stores snorm8, half, float textures, not rgb9e5"):
        fit_model("pca", btf, components=2, precision="rgb9e5")


def test_projection_reads_unaligned_and_aligned_tiles_alike(rng, device):
    """A planar tile the kernel may read in place (aligned) and one it must copy first (an
    address 4 bytes past the alignment) give the same Eigen-Textures and errors."""
    from btfcl.compute.gemm import Gemm
    from btfcl.core.memory import ALIGNMENT, aligned_empty

    nv, nl, n, c = 2, 9, 32, 3
    values = rng.normal(size=(nv, nl, 3, n)).astype(np.float32)
    aligned = aligned_empty(values.shape)
    aligned[...] = values
    raw = aligned_empty((values.size + ALIGNMENT,))
    unaligned = raw[1:1 + values.size].reshape(values.shape)
    unaligned[...] = values
    assert unaligned.ctypes.data % ALIGNMENT == 4
    basis = np.stack([np.linalg.qr(rng.normal(size=(nl, c)))[0] for _ in range(nv)])
    project = pca._Projection(Gemm(device), c, basis, np.ones((nv, c + 1)))
    (first, first_errors), (second, second_errors) = project(aligned), project(unaligned)
    np.testing.assert_array_equal(first, second)
    for kind in first_errors:
        for a, b in zip(first_errors[kind], second_errors[kind], strict=True):
            np.testing.assert_array_equal(a, b)


def test_half_export_of_values_beyond_the_half_range_is_refused(rng):
    btf = low_rank_btf(rng)
    big = Btf.from_array(btf.to_array() * 1e5, btf.views, btf.lights)
    with pytest.raises(BtfclError, match="exceed the half-float range"):
        fit_model("pca", big, components=2, precision="half")
    assert fit_model("pca", big, components=2).manifest["fit"]["precision"] == "float"


def test_non_finite_input_is_reported_with_its_place(rng):
    from btfcl.core.metrics import NonFiniteError

    data = low_rank_btf(rng).to_array()
    data[1, 2, 3, 4, 0] = np.nan
    btf = Btf.from_array(data, random_directions(rng, 5), random_directions(rng, 9))
    with pytest.raises(NonFiniteError, match=r"input has 1 NaN .* texel \(row 3, col 4\)"):
        fit_model("pca", btf, components=2)
