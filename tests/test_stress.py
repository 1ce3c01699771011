"""Numerical stress tests for every model: random HDR materials (hypothesis) and named
adversarial cases. Each fit must write only finite values, report the eps its decoded
output has, fit no worse than the all-zero model (RMSE) and account for every LM problem in
its status histogram and per-texel status map."""

import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import random_directions
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from btfcl import Btf
from btfcl.compute.lm import RUNNING, STATUS_NAMES
from btfcl.core.directions import DirectionSet
from btfcl.core.metrics import evaluate
from btfcl.models import fit_model, load_model, pca_reference, specs
from btfcl.models.lobes import EXPONENT_MAX
from btfcl.output.model import ModelOutput, read_map, write_model

MODELS = list(specs())
SMALL = {"laf": {"lobes": 2, "starts": 2, "iterations": 15},
         "slaf": {"lobes": 1, "starts": 1, "iterations": 10},
         "rf": {"lobes": 1, "starts": 1, "iterations": 10},
         "pca": {"components": 3},
         "lpca": {"clusters": 3, "components": 2, "training_texels": 0, "iterations": 6}}
EPS_AGREEMENT = 1e-3       # relative: the eps a fit reports against the decoded output's,
FLOAT32_FLOOR = 1e-5       # ... or this times the mean |value|: float32 rounding of exact fits
RMSE_SLACK = 1e-3          # relative: fits no worse than predicting zero, up to quantization


def fit_and_check(model: str, btf: Btf, **options) -> tuple[ModelOutput, np.ndarray]:
    """Fit, write, read back; check finiteness, the reported eps, the zero-model bound and
    the LM histogram. Returns the fit and its decoded values (V, L, H, W, 3)."""
    output = fit_model(model, btf, **{**SMALL[model], **options})
    for name, texture in output.textures.items():
        for array in texture.arrays:
            assert np.all(np.isfinite(array)), f"{model}: non-finite values in {name}"
    with tempfile.TemporaryDirectory() as folder:
        write_model(output, Path(folder) / "m")
        fitted = load_model(Path(folder) / "m")
        decoded = fitted.btf().to_array().astype(np.float64)
        report = evaluate(fitted.btf(), btf, ciede2000=False)
        status = (read_map(Path(folder) / "m", fitted.manifest, "lm_status")
                  if "lm" in output.manifest["fit"] else None)
    assert np.all(np.isfinite(decoded))
    fit = output.manifest["fit"]
    data = btf.to_array().astype(np.float64)
    floor = FLOAT32_FLOOR * np.abs(data).mean()
    if "lobes" in output.textures:
        # a lobe max(C.(v*l), 0)^n in float32 is off by up to n 2^-23 of its value
        exponents = np.concatenate([a[..., 3].ravel() for a in output.textures["lobes"].arrays])
        floor += exponents.max() * 2.0**-23 * np.abs(data).max()
    assert np.isfinite(fit["eps_avg"])
    assert fit["eps_avg"] == pytest.approx(report.eps_avg, rel=EPS_AGREEMENT, abs=floor)
    zero_rmse = np.sqrt(np.mean(data**2))
    assert report.rmse <= zero_rmse * (1 + RMSE_SLACK) + 1e-30
    if status is not None:
        nv, _, h, w, _ = btf.shape
        problems = h * w * (nv if model == "rf" else 1)
        assert sum(fit["lm"]["status"].values()) == problems
        assert status.shape == (h, w) and np.all(status > RUNNING)   # every texel finished
        if model != "rf":                  # one problem per texel: the map is the histogram
            counts = np.bincount(status.ravel(), minlength=len(STATUS_NAMES))
            assert {STATUS_NAMES[c]: int(k) for c, k in enumerate(counts) if k} == \
                fit["lm"]["status"]
    return output, decoded


def material(data: np.ndarray, views: DirectionSet | None = None,
             lights: DirectionSet | None = None, seed: int = 0) -> Btf:
    rng = np.random.default_rng(seed)
    nv, nl = data.shape[:2]
    return Btf.from_array(data.astype(np.float32),
                          views or random_directions(rng, nv, "views"),
                          lights or random_directions(rng, nl, "lights"))


def hdr_material(seed: int, shape: tuple[int, int, int, int], low: float,
                 span: float) -> Btf:
    """A material of shape (V, L, H, W) with values 10^u, u uniform in [low, low + span]."""
    rng = np.random.default_rng(seed)
    return material(10.0 ** rng.uniform(low, low + span, (*shape, 3)), seed=seed)


@st.composite
def hdr_materials(draw):
    """Small materials whose values span 1e-6 to 1e4 (log-uniform), odd sizes included."""
    seed = draw(st.integers(0, 2**31))
    shape = (draw(st.integers(3, 6)), draw(st.integers(4, 8)),
             draw(st.integers(1, 5)), draw(st.integers(1, 7)))
    return hdr_material(seed, shape, draw(st.floats(-6, 2)), draw(st.floats(0, 2)))


@pytest.mark.parametrize("model", MODELS)
@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(btf=hdr_materials())
def test_random_hdr_materials(model, btf):
    texels = btf.shape[2] * btf.shape[3]
    clusters = {"clusters": min(3, texels)} if model == "lpca" else {}
    fit_and_check(model, btf, **clusters)


@pytest.mark.parametrize("seed, shape", [(2738, (6, 5, 1, 5)), (5480, (6, 6, 2, 5))])
def test_lobe_start_that_overflows_off_its_subset(seed, shape):
    """In these materials the best LAF start, ranked on a third of the samples, has a lobe so
    steep that it overflows float32 on the other samples; the fit restarts from bounded
    lobes instead of exporting non-finite albedos."""
    fit_and_check("laf", hdr_material(seed, shape, 0.0, 1.0))


@pytest.mark.parametrize("model", MODELS)
def test_all_zero_material_is_fitted_exactly(model):
    _, decoded = fit_and_check(model, material(np.zeros((4, 5, 3, 2, 3))))
    assert np.all(decoded == 0)


@pytest.mark.parametrize("model", MODELS)
def test_constant_texels(model):
    values = np.broadcast_to(np.array([0.2, 0.5, 3.0]), (4, 6, 3, 3, 3))
    output, _ = fit_and_check(model, material(values.copy()))
    if model in ("pca", "lpca"):                  # the mean represents a constant exactly
        assert output.manifest["fit"]["eps_avg"] < 1e-3


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (5, 3), (7, 1)])
def test_single_texel_and_odd_sizes(rng, model, shape):
    clusters = {"clusters": min(3, shape[0] * shape[1])} if model == "lpca" else {}
    fit_and_check(model, material(rng.uniform(0, 1, (4, 6, *shape, 3)),
                                  seed=int(rng.integers(1000))), **clusters)


@pytest.mark.parametrize("model", MODELS)
def test_directions_only_near_the_horizon(rng, model):
    views = DirectionSet(rng.uniform(80, 89.5, 4), rng.uniform(0, 360, 4), "views")
    lights = DirectionSet(rng.uniform(80, 89.5, 6), rng.uniform(0, 360, 6), "lights")
    fit_and_check(model, material(rng.uniform(0, 1, (4, 6, 3, 2, 3)), views, lights))


@pytest.mark.parametrize("model", MODELS)
def test_duplicated_directions(rng, model):
    views = DirectionSet([0, 30, 30, 50], [0, 10, 10, 100], "views")
    lights = DirectionSet([0, 20, 40, 40, 60, 70], [0, 50, 100, 100, 200, 300], "lights")
    data = rng.uniform(0, 1, (4, 6, 2, 3, 3))
    data[2] = data[1]                              # a duplicated direction measures the same
    data[:, 3] = data[:, 2]
    fit_and_check(model, material(data, views, lights))


def test_more_pca_components_than_the_rank(rng):
    """Rank-1 views: the extra components are zero and the fit is exact."""
    weights = rng.uniform(0.5, 1, (4, 6, 1, 1, 1))
    image = rng.uniform(0, 1, (1, 1, 3, 4, 3))
    output, _ = fit_and_check("pca", material(weights * image), components=5)
    assert output.manifest["fit"]["eps_avg"] < 1e-3 * np.abs(weights * image).mean()


def test_more_lpca_clusters_than_distinct_texels(rng):
    texels = rng.uniform(0, 1, (4, 6, 1, 2, 3))
    data = np.tile(texels, (1, 1, 3, 2, 1))         # 2 distinct texels in 12
    output, _ = fit_and_check("lpca", material(data), clusters=6, components=1)
    assert output.manifest["fit"]["eps_avg"] < 1e-2 * data.mean()


@pytest.mark.parametrize("model", ["laf", "slaf", "rf"])
def test_exponents_driven_to_their_bound(rng, model):
    """A mirror-like lobe much sharper than EXPONENT_MAX: exponents stay bounded, values
    finite."""
    views = random_directions(rng, 5, "views", max_theta=60)
    views = DirectionSet(views.theta_deg + 5, views.phi_deg, "views")
    # lights at the mirror directions and 3 degrees beside them: the best lobe is sharper
    # than any exponent can be
    mirrors = DirectionSet(np.tile(views.theta_deg, 2), np.concatenate(
        [views.phi_deg + 180, views.phi_deg + 180 + 3 / np.sin(np.radians(views.theta_deg))]),
        "lights")
    alignment = np.clip((views.vectors * [-1.0, -1.0, 1.0]) @ mirrors.vectors.T, 0, 1)
    data = mirrors.vectors[None, :, 2] * (0.05 + 20 * alignment**20000)
    values = np.broadcast_to(data[..., None, None, None], (5, 10, 2, 2, 3)).copy()
    lights = mirrors
    output, _ = fit_and_check(model, material(values, views, lights), iterations=50)
    exponents = np.concatenate([a[..., 3].ravel() for a in output.textures["lobes"].arrays])
    assert np.all((exponents > 0) & (exponents <= EXPONENT_MAX))
    if model == "rf":       # one lobe per view: nothing but the bound stops it
        assert exponents.max() > 0.9 * EXPONENT_MAX


@pytest.mark.parametrize("model", MODELS)
def test_same_result_across_tile_sizes_and_runs(rng, model):
    btf = material(rng.uniform(0, 1, (4, 6, 5, 6, 3)), seed=int(rng.integers(1000)))
    _, whole = fit_and_check(model, btf, tile_shape=(5, 6))
    _, again = fit_and_check(model, btf, tile_shape=(5, 6))
    np.testing.assert_array_equal(whole, again)
    # other tiles sum in another order (PCA's Gram matrices, per tile), which may move a
    # value across an 8-bit code's rounding boundary: compared as float textures
    whole, rows = (fit_and_check(model, btf, tile_shape=shape, precision="float")[1]
                   for shape in ((5, 6), (2, 6)))
    np.testing.assert_allclose(rows, whole, rtol=1e-3, atol=1e-4 * np.abs(whole).max())


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(btf=hdr_materials(), components=st.integers(1, 3))
def test_pca_on_hdr_data_matches_the_float64_reference(btf, components):
    """float32 PCA against a float64 SVD of the same data: eps within 1% (or the float32
    floor) at every magnitude."""
    data = btf.to_array().astype(np.float64)
    eps = fit_model("pca", btf, components=components, precision="float").manifest["fit"]
    reference = pca_reference.fit(data, components)
    optimum = np.linalg.norm(pca_reference.reconstruct(*reference, data.shape) - data,
                             axis=-1).mean()
    assert eps["eps_avg"] <= optimum * 1.01 + FLOAT32_FLOOR * np.abs(data).mean()
