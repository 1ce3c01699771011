import colour
import numpy as np
import pytest

from btfcl import Btf
from btfcl.core import metrics as metrics_module
from btfcl.core import threads as threads_module
from btfcl.core.errors import ShapeError
from btfcl.core.metrics import TAIL_MANTISSA_BITS, ErrorTail, NonFiniteError, evaluate
from tests.conftest import random_btf, random_directions


def perturbed(btf: Btf, rng, scale=0.05) -> Btf:
    data = btf.to_array() + rng.normal(0, scale, btf.shape).astype(np.float32)
    return Btf.from_array(data, btf.views, btf.lights)


def reference_errors(candidate: np.ndarray, reference: np.ndarray) -> dict:
    """The measures written out directly on whole float64 arrays."""
    c, r = candidate.astype(np.float64), reference.astype(np.float64)
    norms = np.linalg.norm(c - r, axis=-1)
    eps = norms.mean(axis=(0, 1))
    rmse = np.sqrt(np.mean((c - r) ** 2))
    y = r @ np.array([0.2126, 0.7152, 0.0722])
    scale = 1 / np.quantile(y, 0.999)
    srgb = colour.RGB_COLOURSPACES["sRGB"]

    def lab(x):
        xyz = (x.reshape(-1, 3) * scale) @ srgb.matrix_RGB_to_XYZ.T
        return colour.XYZ_to_Lab(xyz, illuminant=srgb.whitepoint)

    delta = colour.delta_E(lab(r), lab(c), method="CIE 2000").mean()
    return {"eps": eps, "rmse": rmse, "psnr": 20 * np.log10(r.max() / rmse), "de": delta,
            "tail": np.quantile(norms, 0.999, method="inverted_cdf"), "max": norms.max()}


BIN = 1 + 2.0 ** -TAIL_MANTISSA_BITS      # the tail's bins: a quantile within one


def test_against_direct_computation(rng):
    reference = random_btf(rng, 4, 5, 11, 13)
    candidate = perturbed(reference, rng)
    report = evaluate(candidate, reference, tile_shape=(4, 5))
    expected = reference_errors(candidate.to_array(), reference.to_array())
    # evaluate differences float32 data in float32 and sums in float64: float32 rounding
    np.testing.assert_allclose(report.eps_map, expected["eps"], rtol=1e-6)
    assert report.eps_avg == pytest.approx(expected["eps"].mean(), rel=1e-6)
    assert report.eps_min == pytest.approx(expected["eps"].min(), rel=1e-6)
    assert report.eps_max == pytest.approx(expected["eps"].max(), rel=1e-6)
    assert report.rmse == pytest.approx(expected["rmse"], rel=1e-6)
    assert report.psnr_db == pytest.approx(expected["psnr"], rel=1e-6)
    assert report.ciede2000_mean == pytest.approx(expected["de"], rel=1e-6)
    assert report.samples == 4 * 5 * 11 * 13 * 3
    assert report.error_max == pytest.approx(expected["max"], rel=1e-6)
    assert expected["tail"] * (1 - 1e-6) <= report.error_tail <= expected["tail"] * BIN
    assert report.to_dict()["sample_error_p999"] == report.error_tail


@pytest.mark.parametrize(("views", "cores"), [(1, 2), (3, 2), (5, 3), (4, 1)])
def test_slabs_of_views_on_every_core_give_the_same_measures(rng, monkeypatch, views, cores):
    # a tile is compared in one slab of views per core, fewer where it has fewer views
    monkeypatch.setattr(metrics_module, "usable_cores", lambda: cores)
    monkeypatch.setattr(threads_module, "usable_cores", lambda: cores)
    reference = random_btf(rng, views, 5, 7, 6)
    candidate = perturbed(reference, rng)
    report = evaluate(candidate, reference, tile_shape=(3, 4), ciede2000=False)
    expected = reference_errors(candidate.to_array(), reference.to_array())
    np.testing.assert_allclose(report.eps_map, expected["eps"], rtol=1e-6)
    assert report.rmse == pytest.approx(expected["rmse"], rel=1e-6)
    assert report.peak == reference.to_array().max()
    assert report.error_max == pytest.approx(expected["max"], rel=1e-6)
    assert expected["tail"] * (1 - 1e-6) <= report.error_tail <= expected["tail"] * BIN


@pytest.mark.parametrize("q", [0.5, 0.9, 0.999, 1.0])
def test_the_error_tail_bounds_each_quantile_within_one_bin(rng, q):
    errors = rng.lognormal(-3, 2, 100_000)
    errors[:50] = 0.0                                  # exact zeros count in the lowest bin
    tail = ErrorTail()
    for part in np.array_split(errors, 7):
        tail.add(part)
    exact = np.quantile(errors, q, method="inverted_cdf")
    assert exact <= tail.quantile(q) <= exact * BIN
    assert tail.maximum == errors.max() and ErrorTail().quantile(q) == 0.0
    extremes = ErrorTail()                   # float64 beyond float32's range at both ends
    extremes.add(np.array([-0.0, 1e-50, 1e-30, 1e300]))
    assert extremes.quantile(1.0) == 1e300 and extremes.quantile(0.5) <= 1e-40
    assert 1e-30 <= extremes.quantile(0.75) <= 1e-30 * BIN


def test_identical_inputs_give_zero_error(rng):
    btf = random_btf(rng)
    report = evaluate(btf, btf)
    assert report.eps_max == 0 and report.rmse == 0 and report.ciede2000_mean == 0
    assert report.to_dict()["psnr_db"] is None and report.psnr_db == float("inf")


@pytest.mark.parametrize("cap", [10**9, 500])
def test_results_do_not_depend_on_the_tile_size(rng, monkeypatch, cap):
    monkeypatch.setattr(metrics_module, "SAMPLE_CAP", cap)   # 500: subsampled CIEDE2000
    reference = random_btf(rng, 3, 4, 17, 10)
    candidate = perturbed(reference, rng)
    reports = [evaluate(candidate, reference, tile_shape=t) for t in ((1, 1), (5, 3), (17, 10))]
    for other in reports[1:]:
        np.testing.assert_allclose(other.eps_map, reports[0].eps_map, rtol=1e-13)
        assert other.rmse == pytest.approx(reports[0].rmse, rel=1e-12)
        assert other.ciede2000_mean == pytest.approx(reports[0].ciede2000_mean, rel=1e-12)
        assert other.ciede2000_samples == reports[0].ciede2000_samples
    assert (reports[0].ciede2000_samples < 3 * 4 * 17 * 10) == (cap == 500)


def test_a_chunked_input_sets_the_tiles_whichever_side_it_is_on(rng, tmp_path, monkeypatch):
    """The evaluation reads a store in tiles aligned to its chunks, as candidate or as
    reference, and the measures do not depend on the order's tiling."""
    from btfcl.io import save_btf
    from btfcl.io.store import read_store

    memory = random_btf(rng, 3, 4, 40, 36)
    monkeypatch.setattr(metrics_module, "EVALUATION_TILE_BYTES", 100 * memory.texel_bytes)
    save_btf(perturbed(memory, rng), tmp_path / "s.zarr")
    store = read_store(tmp_path / "s.zarr")
    aligned = store.default_tile_shape(metrics_module.EVALUATION_TILE_BYTES)
    assert memory.default_tile_shape(metrics_module.EVALUATION_TILE_BYTES) != aligned
    assert metrics_module.evaluation_tile_shape(store, memory) == aligned
    assert metrics_module.evaluation_tile_shape(memory, store) == aligned
    forward, backward = evaluate(store, memory), evaluate(memory, store)
    np.testing.assert_allclose(forward.eps_map, backward.eps_map, rtol=1e-6)


def test_incompatible_and_non_finite_inputs(rng):
    a = random_btf(rng, 3, 4, 5, 6)
    with pytest.raises(ShapeError, match=r"candidate has shape \(3, 4, 5, 7, 3\)"):
        evaluate(random_btf(rng, 3, 4, 5, 7), a)
    other = Btf.from_array(a.to_array(), random_directions(rng, 3), a.lights)
    with pytest.raises(ShapeError, match="different view directions"):
        evaluate(other, a)
    data = a.to_array()
    data[1, 2, 3, 4, 0] = np.nan
    data[2, 2, 4, 4, 1] = np.inf
    bad = Btf.from_array(data, a.views, a.lights)
    with pytest.raises(NonFiniteError, match=r"candidate has 2 NaN or infinite values .*"
                                             r"texel \(row 3, col 4\), view 1, light 2"):
        evaluate(bad, a, tile_shape=(5, 6))


def test_largest_magnitude_reads_the_extremes(rng):
    from btfcl.core.precision import largest_magnitude

    a, b = rng.normal(size=(5, 7)), rng.normal(size=3) * 10
    assert largest_magnitude(a, b) == np.abs(np.concatenate([a.ravel(), b])).max()
    assert largest_magnitude(-np.ones(2) * 3, np.zeros(0)) == 3.0
    assert largest_magnitude() == 0.0


def test_differences_beyond_float32_squares_stay_finite(rng):
    """A diverged candidate (differences of 1e20, whose float32 squares overflow) gives a
    finite RMSE and PSNR: squares are taken in float64."""
    reference = random_btf(rng, 2, 3, 4, 5)
    far = Btf.from_array(reference.to_array() + np.float32(1e20), reference.views,
                         reference.lights)
    report = evaluate(far, reference, ciede2000=False)
    assert report.rmse == pytest.approx(1e20, rel=1e-6)
    assert np.isfinite(report.psnr_db)
