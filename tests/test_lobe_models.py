"""LAF, SLAF and RF: fits, export and decoding, the nesting guarantee, the OpenCL moments and
error kernels against NumPy, and the paper's storage counts."""

import itertools

import numpy as np
import pytest

from btfcl import Btf
from btfcl.compute.lm import STALLED, STATUS_NAMES
from btfcl.core.directions import DirectionSet, ubo2003
from btfcl.core.errors import BtfclError, DirectionError
from btfcl.core.metrics import evaluate
from btfcl.core.precision import RGB9E5_MAX
from btfcl.models import fit_model, get_spec, load_model, lobe_fit
from btfcl.models import slaf as slaf_module
from btfcl.models.lobe_fit import LOBE_PRECISION, LobeKernels, light_geometry, nonnegative_pair
from btfcl.models.lobes import lobe_sum, per_view_lobes, within_measured
from btfcl.output.model import write_model
from btfcl.synth.materials import material_names
from btfcl.synth.render import synthesize
from tests.conftest import exponent_variable

LOBE_MODELS = ("laf", "slaf", "rf")


@pytest.fixture(scope="module")
def material():
    return synthesize("leather", 5, ubo2003(), seed=2)


@pytest.fixture(scope="module")
def fitted(material, tmp_path_factory):
    folder = tmp_path_factory.mktemp("lobes")
    outputs = {}
    for name in LOBE_MODELS:
        outputs[name] = fit_model(name, material, lobes=2, tile_shape=(3, 5))
        write_model(outputs[name], folder / name)
    return {name: (outputs[name], folder / name) for name in LOBE_MODELS}


def test_paper_counts_at_the_paper_settings(fitted):
    shape = (81, 81, 256, 256, 3)
    assert get_spec("laf").storage({"lobes": 2}, shape) == {"paper_values_per_texel": 14,
                                                            "paper_bytes_per_texel": 22}
    assert get_spec("slaf").storage({"lobes": 2}, shape) == {"paper_values_per_texel": 257,
                                                             "paper_bytes_per_texel": 508}
    assert get_spec("rf").storage({"lobes": 2}, shape) == {"paper_values_per_texel": 894,
                                                           "paper_bytes_per_texel": 1785}
    counts = {"laf": 14, "slaf": 257, "rf": 894}
    for name, (output, _) in fitted.items():
        assert output.manifest["storage"]["paper_values_per_texel"] == counts[name]


def test_decoding_the_export_gives_the_fit_error(fitted, material):
    for output, path in fitted.values():
        report = evaluate(load_model(path).btf(), material, ciede2000=False)
        assert report.eps_avg == pytest.approx(output.manifest["fit"]["eps_avg"], rel=1e-5)
        chosen = output.manifest["fit"]["precision"]
        assert output.textures["albedo"].precision == chosen
        assert output.textures["lobes"].precision == LOBE_PRECISION[chosen]


def test_each_precision_stores_what_the_fit_measured(material, tmp_path):
    """The shared-exponent and half outputs decode to the eps the fit measured for them
    (lobes in half floats, albedos solved again for them), and auto takes the fewest bytes
    within 1%."""
    for model in LOBE_MODELS:
        for precision in ("rgb9e5", "half"):
            output = fit_model(model, material, lobes=2, starts=1, precision=precision)
            write_model(output, tmp_path / f"{model}_{precision}")
            report = evaluate(load_model(tmp_path / f"{model}_{precision}").btf(), material,
                              ciede2000=False)
            fit = output.manifest["fit"]
            assert report.eps_avg == pytest.approx(fit["eps_avg"], rel=1e-5)
            assert output.textures["lobes"].precision == "half"
            assert output.textures["lobes"].arrays[0].dtype == np.float16
        sizes = {kind: fit_model(model, material, lobes=2, starts=1, precision=kind)
                 .manifest["storage"]["stored_bytes"] for kind in ("rgb9e5", "half", "float")}
        assert sizes["rgb9e5"] < sizes["half"] < sizes["float"]


def test_peak_normalised_rescales_near_zero_lobes_and_keeps_the_model(rng):
    views, count, n = 4, 2, 32
    light = rng.normal(size=(40, 3)) * [1, 1, 0.4] + [0, 0, 1]
    light[:, 2] = np.abs(light[:, 2]) + 0.05                # lights above the horizon
    light /= np.linalg.norm(light, axis=1, keepdims=True)
    lobes = np.empty((views, 4 * count, n))
    lobes[:, 0::4] = rng.uniform(-0.5, 0.5, (views, count, n))
    lobes[:, 1::4] = rng.uniform(-0.5, 0.5, (views, count, n))
    lobes[:, 2::4] = rng.uniform(0.3, 1.0, (views, count, n))
    lobes[:, 3::4] = rng.uniform(2, 60, (views, count, n))
    for k in range(count):                      # both lobes below 1e-6 at every light
        lobes[:, 4 * k:4 * k + 3] *= 1e-4     # |C| < 1.3: (1.3e-4)^2 < 1e-6
    lobes[:, 4:7, ::3] = [[0.0], [0.0], [-1.0]]   # lobe 1 zero at every light there
    where = rng.uniform(size=(views, n)) < 0.7
    scaled = lobe_fit.peak_normalised(lobes, light, where)

    def per_lobe(theta):
        shaped = theta.reshape(views, count, 4, n).transpose(0, 3, 1, 2)    # (V, n, K, 4)
        return np.stack([lobe_sum(shaped[:, :, k:k + 1], light) for k in range(count)])

    before, after = per_lobe(lobes), per_lobe(scaled)                     # (K, L, V, n)
    np.testing.assert_array_equal(scaled[:, 3::4], lobes[:, 3::4])        # exponents kept
    np.testing.assert_array_equal(scaled[:, :, ~where.any(0)], lobes[:, :, ~where.any(0)])
    np.testing.assert_array_equal(scaled[:, 4:7, ::3], lobes[:, 4:7, ::3])  # zero lobes kept
    lit = before.max((0, 1)) > 0                                          # (V, n)
    ratio = np.where(lit, after.max((0, 1)) / np.where(lit, before.max((0, 1)), 1), 1.0)
    normal = before > 1e-280                     # below, float64 has lost the digits compared
    np.testing.assert_allclose(after[normal], (before * ratio)[normal], rtol=1e-9)  # lobes x t
    assert np.all(after[~normal] <= 1e-280 * np.broadcast_to(ratio, before.shape)[~normal])
    assert np.all(ratio[~where] == 1) and np.all(ratio[where & lit] > 1e6)
    np.testing.assert_allclose(after.max((0, 1))[where & lit], 1.0, rtol=1e-12)


def test_rf_albedos_fit_half_floats_where_lobes_vanish():
    """On the 16² stone, RF views whose lobes nearly vanish at every light were fitted with
    albedos up to 1.3e20; rescaled, every albedo of every precision stays below half the
    largest RGB9E5 value (nothing saturates) and auto stores rgb9e5."""
    btf = synthesize("stone", 16, ubo2003(), seed=0)
    output = fit_model("rf", btf, lobes=2)
    assert output.manifest["fit"]["precision"] == "rgb9e5"
    for precision in ("rgb9e5", "half", "float"):
        albedo = fit_model("rf", btf, lobes=2, precision=precision).textures["albedo"]
        assert np.abs(albedo.arrays[0].astype(np.float64)).max() <= RGB9E5_MAX / 2, precision


def test_nested_models_never_fit_worse_than_laf(fitted, material):
    maps = {name: evaluate(load_model(path).btf(), material, ciede2000=False).eps_map
            for name, (_, path) in fitted.items()}
    for name in ("slaf", "rf"):
        assert np.all(maps[name] <= maps["laf"] * (1 + 1e-6) + 1e-9), name
        assert maps[name].mean() < maps["laf"].mean()


def test_fits_recover_an_exact_laf_material(rng):
    d = ubo2003()
    h, w = 3, 4
    c = rng.uniform(0.7, 1.0, (h * w, 1))
    theta = np.concatenate([-c, -c, c * 1.02, exponent_variable(rng.uniform(8, 20, (h * w, 1)))],
                           axis=1)
    rho_d = rng.uniform(0.05, 0.4, (h * w, 3))
    rho_s = rng.uniform(0.2, 0.8, (h * w, 3))
    lobes = per_view_lobes(theta, d.vectors)                                # (V, n, 4)
    lobes[..., 3] = 1000 / (1 + np.exp(-lobes[..., 3]))
    s = lobe_sum(lobes[:, :, None, :], d.vectors)                           # (L, V, n)
    data = d.vectors[:, 2, None, None, None] * (rho_d + rho_s * s[..., None])
    btf = Btf.from_array(data.transpose(1, 0, 2, 3).reshape(81, 81, h, w, 3), d, d)
    for name in LOBE_MODELS:
        report = fit_model(name, btf, lobes=1, precision="float").manifest["fit"]
        assert report["eps_avg"] < 1e-3 * float(np.abs(data).mean())


def test_results_do_not_depend_on_the_tile_shape(material, fitted):
    other = fit_model("laf", material, lobes=2, tile_shape=(5, 2)).manifest["fit"]
    assert other["eps_avg"] == pytest.approx(fitted["laf"][0].manifest["fit"]["eps_avg"],
                                             rel=1e-6)


def test_lm_histograms_are_reported(fitted, material):
    report = fitted["rf"][0].manifest["fit"]["lm"]
    assert sum(report["status"].values()) == 25 * 81      # one problem per texel and view
    assert sum(report["iterations"].values()) == 25 * 81
    assert set(report["status"]) <= set(STATUS_NAMES[1:])         # every problem finished


def test_moment_and_error_kernels_match_numpy(rng, device):
    lobes_count, views, lights, n = 2, 3, 10, 16
    light = rng.normal(size=(lights, 3)) * [1, 1, 0.4] + [0, 0, 1]
    light /= np.linalg.norm(light, axis=1, keepdims=True)
    geometry = light_geometry(type("D", (), {"vectors": light})())
    planar = rng.uniform(0, 1, (views, lights, 3, n)).astype(np.float32)
    lobes = np.empty((views, 4 * lobes_count, n))
    lobes[:, 0::4] = rng.uniform(-0.5, 0.5, (views, lobes_count, n))
    lobes[:, 1::4] = rng.uniform(-0.5, 0.5, (views, lobes_count, n))
    lobes[:, 2::4] = rng.uniform(0.3, 1.0, (views, lobes_count, n))
    lobes[:, 3::4] = rng.uniform(0.5, 40, (views, lobes_count, n))
    lobes = lobes.astype(np.float32)
    kernels = LobeKernels(device, lobes_count)
    data = kernels.upload(planar)
    moments = kernels.moments(data, lobes, geometry)
    per_lobe = lobes.astype(np.float64).reshape(views, lobes_count, 4, n).transpose(0, 3, 1, 2)
    s = lobe_sum(per_lobe, light)                                          # (L, V, n)
    lz = light[:, 2, None, None]
    y = planar.astype(np.float64).transpose(1, 0, 2, 3)                     # (L, V, 3, n)
    expected = np.concatenate([
        np.stack([(lz**2 * s**k).sum(0) for k in range(3)], 1),
        (lz[..., None] * y).sum(0), (lz[..., None] * s[:, :, None] * y).sum(0)], axis=1)
    np.testing.assert_allclose(moments, expected, rtol=2e-5, atol=1e-6)
    diffuse = rng.uniform(0, 0.5, (views, 3, n)).astype(np.float32)
    albedo = rng.uniform(0, 0.5, (views, 3, n)).astype(np.float32)
    eps, squares = kernels.errors(data, lobes, diffuse, albedo, geometry)
    model = lz[..., None] * (diffuse[None] + albedo[None] * s[:, :, None])
    error = np.linalg.norm(y - model, axis=2)                               # (L, V, n)
    np.testing.assert_allclose(eps, error.sum(0), rtol=2e-5)
    np.testing.assert_allclose(squares, (error**2).sum(0), rtol=2e-5)


def test_nonnegative_pair_is_the_constrained_least_squares_solution(rng):
    a = rng.normal(size=(200, 30, 2))
    b = rng.normal(size=(200, 30)) + a @ np.array([0.5, -0.3])
    q = np.stack([(a[..., 0] ** 2).sum(1), (a[..., 0] * a[..., 1]).sum(1),
                  (a[..., 1] ** 2).sum(1)], -1)
    m = np.einsum("nsj,ns->nj", a, b)
    x = nonnegative_pair(q, m)
    assert np.all(x >= 0)
    best = [min((np.linalg.norm(a[i] @ g - b[i]), tuple(g))
                for g in np.stack(np.meshgrid(*[np.linspace(0, 2, 81)] * 2), -1).reshape(-1, 2))
            for i in range(5)]
    for i in range(5):
        assert np.linalg.norm(a[i] @ x[i] - b[i]) <= best[i][0] + 1e-9


def test_the_status_map_is_a_map_whatever_is_logged(material):
    """Each texel's LM status (uint8, H x W), also when the fit writes log lines."""
    lines = []
    output = fit_model("laf", material, lobes=1, starts=1, iterations=5, log=lines.append)
    status = output.maps["lm_status"]
    assert status.dtype == np.uint8 and status.shape == (material.height, material.width)
    assert set(np.unique(status)) <= {1, 2, 3, 4} and len(lines) == 1
    assert lines[0].startswith("laf 1 lobe: eps avg ") and "LM problems: " in lines[0]


def test_bad_parameters_are_refused(material):
    with pytest.raises(BtfclError, match="lobes: expected an integer from 1 to 4, got 5"):
        fit_model("laf", material, lobes=5)
    with pytest.raises(BtfclError, match="starts: expected an integer >= 1, got 0"):
        fit_model("rf", material, starts=0)
    with pytest.raises(BtfclError, match="precision must be"):
        fit_model("slaf", material, precision="double")


class _Spoiled:
    """A solver whose solutions have no lobe left (each faces away from every sample) and
    claim to have stalled, so that the exported textures tell which texels kept them."""

    def __init__(self, solver):
        self.solver = solver

    def solve(self, *args, **kwargs):
        result = self.solver.solve(*args, **kwargs)
        result.theta.reshape(len(result.theta), -1, 4)[:, :, :3] = [0.0, 0.0, -1.0]
        result.status[:] = STALLED
        return result


@pytest.mark.parametrize(("model", "module"), [("slaf", slaf_module), ("rf", lobe_fit)])
def test_texels_report_the_state_of_the_solution_they_export(material, monkeypatch, model,
                                                             module):
    real = module.lobe_solver
    monkeypatch.setattr(module, "lobe_solver", lambda *args: _Spoiled(real(*args)))
    laf = fit_model("laf", material, lobes=2, tile_shape=(3, 5))
    fitted = fit_model(model, material, lobes=2, tile_shape=(3, 5))
    lobes = fitted.textures["lobes"]
    h, w = material.height, material.width
    faces_away = np.stack([
        (lobes.layout.get(lobes.arrays, slot, slice(0, h), slice(0, w))[..., :3]
         == [0.0, 0.0, -1.0]).all(-1) for slot in range(lobes.layout.count)])
    # per exported solution (SLAF: per texel; RF: per view and texel): its own, or LAF's
    kept = faces_away.reshape(-1, 2, h, w).all(1)
    assert kept.any() and not kept.all()            # both kinds of texel occur
    status = fitted.maps["lm_status"]
    np.testing.assert_array_equal(status == STALLED, kept.any(0))
    np.testing.assert_array_equal(status[~kept.any(0)], laf.maps["lm_status"][~kept.any(0)])
    assert fitted.manifest["fit"]["lm"]["status"]["stalled"] == kept.sum()


@pytest.mark.parametrize("model", LOBE_MODELS)
def test_more_lobes_never_fit_worse_on_any_texel(model):
    # K + 1 lobes nest on K: their fit contains K's, so per texel its eps is at most K's
    every = ubo2003()
    directions = DirectionSet(every.theta_deg[::4], every.phi_deg[::4])
    for name in material_names():
        btf = synthesize(name, 6, directions, directions, seed=1)
        eps = [fit_model(model, btf, lobes=k, precision="float").maps["eps"] for k in (1, 2, 3)]
        for fewer, more in itertools.pairwise(eps):
            assert np.all(more <= fewer * (1 + 1e-6)), name
        assert eps[2].mean() < eps[0].mean(), name


def test_directions_beyond_the_measured_elevation_move_to_it(rng):
    inside = rng.normal(size=(50, 3)) * [1, 1, 0.2] + [0, 0, 1]
    inside /= np.linalg.norm(inside, axis=1, keepdims=True)
    inside = inside[inside[:, 2] >= np.cos(np.radians(75))]
    np.testing.assert_array_equal(within_measured(inside, 75), inside)
    theta = np.radians(rng.uniform(75.5, 180, 50))
    phi = rng.uniform(0, 2 * np.pi, 50)
    beyond = np.column_stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                              np.cos(theta)])
    moved = within_measured(beyond, 75)
    np.testing.assert_allclose(np.linalg.norm(moved, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(moved[:, 2], np.cos(np.radians(75)), atol=1e-12)
    np.testing.assert_allclose(np.arctan2(moved[:, 1], moved[:, 0]),
                               np.arctan2(beyond[:, 1], beyond[:, 0]), atol=1e-12)
    rim = [np.sin(np.radians(75)), 0.0, np.cos(np.radians(75))]    # azimuth 0 straight down
    np.testing.assert_allclose(within_measured(np.array([[0.0, 0.0, -1.0], [1e-9, 0, -1]]), 75),
                               [rim, rim], atol=1e-15)


@pytest.mark.parametrize("model", LOBE_MODELS)
def test_lobes_take_a_grazing_light_at_the_measured_elevation(fitted, model, rng):
    """At a light beyond 75 degrees the model is its value at the light moved to 75 degrees
    (same azimuth), times the cosine's ratio: the lobes never extrapolate."""
    decoder = load_model(fitted[model][1])
    assert decoder.measured_theta == 75
    view = decoder.views.vectors[20]
    for theta in rng.uniform(75.5, 89.5, 3):
        phi = rng.uniform(0, 2 * np.pi)
        light = np.array([np.sin(np.radians(theta)) * np.cos(phi),
                          np.sin(np.radians(theta)) * np.sin(phi), np.cos(np.radians(theta))])
        rim = within_measured(light[None], 75)[0]
        np.testing.assert_allclose(decoder.render(view, light),
                                   decoder.render(view, rim) * light[2] / rim[2], rtol=1e-12)
    with pytest.raises(DirectionError, match=r"light \(0, 0, 0\) has no direction"):
        decoder.render(view, (0, 0, 0))
