"""NaN and infinite input: clear errors by default, and masking (EM fill, finite-only
errors) on request."""

import json

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import random_btf
from test_stress import SMALL

from btfcl import Btf
from btfcl.cli import main
from btfcl.core.masking import count_masked, mean_fill
from btfcl.core.metrics import NonFiniteError, evaluate
from btfcl.io import save_btf
from btfcl.models import fit_model, specs
from btfcl.models.masked import fit_masked
from btfcl.synth.render import synthesize


def with_holes(rng, btf: Btf, fraction: float) -> tuple[Btf, np.ndarray]:
    """A copy with about ``fraction`` of its samples NaN or infinite, and the mask (V, L, H,
    W) of the finite samples."""
    data = btf.to_array()
    valid = rng.uniform(size=data.shape[:4]) >= fraction
    holes = np.where(rng.uniform(size=data.shape[:4]) < 0.5, np.nan, np.inf)
    data[~valid, rng.integers(3)] = holes[~valid]
    return Btf.from_array(data, btf.views, btf.lights), valid


def test_masked_evaluation_matches_a_float64_reference(rng):
    reference = random_btf(rng)
    candidate = Btf.from_array(reference.to_array() + rng.normal(0, 0.1, reference.shape),
                               reference.views, reference.lights)
    holey, valid = with_holes(rng, reference, 0.2)
    valid[:, :, 0, 0] = False                          # one texel without a finite sample
    data = holey.to_array()
    data[:, :, 0, 0, 1] = np.nan
    holey = Btf.from_array(data, reference.views, reference.lights)
    report = evaluate(candidate, holey, tile_shape=(3, 4), masked=True)
    norms = np.linalg.norm(candidate.to_array().astype(np.float64)
                           - reference.to_array().astype(np.float64), axis=-1)
    expected = np.where(valid, norms, 0).sum((0, 1)) / np.maximum(valid.sum((0, 1)), 1)
    # float32 differences of the float32 data, float64 sums: float32 rounding
    np.testing.assert_allclose(report.eps_map, expected, rtol=1e-6, atol=1e-12)
    rmse = np.sqrt(np.sum(np.where(valid, norms, 0) ** 2) / (3 * valid.sum()))
    assert report.rmse == pytest.approx(rmse, rel=1e-6)
    assert report.samples == 3 * valid.sum() and report.ciede2000_mean is not None
    with pytest.raises(NonFiniteError, match="--mask-nonfinite"):
        evaluate(candidate, holey)


def test_unmasked_fit_names_the_total_and_the_first_place(rng):
    btf, valid = with_holes(rng, random_btf(rng, lights=9), 0.05)
    with pytest.raises(NonFiniteError) as raised:
        fit_model("pca", btf, components=2, tile_shape=(2, 9))
    message = str(raised.value)
    assert f"in all {(~valid).sum()} (view, light, texel) samples of" in message
    assert f"{(~valid).any((0, 1)).sum()} texels" in message and "--mask-nonfinite" in message
    first_tile = next(r for r in range(0, btf.height, 2) if (~valid[:, :, r:r + 2]).any())
    v, li, r, c = np.argwhere(~valid[:, :, first_tile:first_tile + 2])[0]
    assert f"texel (row {first_tile + r}, col {c}), view {v}, light {li}" in message
    assert count_masked(btf).samples == (~valid).sum()


def test_mean_fill_uses_the_view_then_the_texel():
    tile = np.ones((2, 3, 1, 2, 3))
    tile[0, :, 0, 0] = [[1, 1, 1], [3, 3, 3], [np.nan] * 3]     # view 0, texel 0: mean 2
    tile[1, :, 0, 0] = np.nan                                    # view 1: the texel's mean
    tile[:, :, 0, 1] = np.nan                                    # texel 1: nothing finite
    valid = np.isfinite(tile).all(-1)
    fill = mean_fill(slice(0, 1), slice(0, 2), tile, valid)
    assert np.all(fill[0, 2, 0, 0] == 2) and np.all(fill[1, 0, 0, 0] == 2)
    assert np.all(fill[:, :, 0, 1] == 0)


@pytest.mark.parametrize("model", list(specs()))
def test_masked_fits_of_every_model(rng, model):
    btf, valid = with_holes(rng, synthesize("leather", 6, seed=int(rng.integers(100))), 0.03)
    output = fit_masked(model, btf, **SMALL[model])
    for texture in output.textures.values():
        assert all(np.all(np.isfinite(a)) for a in texture.arrays)
    fit = output.manifest["fit"]
    assert fit["masked"] == {"samples": int((~valid).sum()),
                             "texels": int((~valid).any((0, 1)).sum()), "passes": 2}
    assert np.isfinite(fit["eps_avg"]) and fit["eps_min"] <= fit["eps_avg"] <= fit["eps_max"]


def test_masked_pca_approaches_the_fit_without_the_holes(rng):
    """With 5% of the samples masked, PCA on the rest stays close to PCA on all the data
    (measured on the finite samples), and each EM pass improves it."""
    clean = synthesize("stone", 12, seed=int(rng.integers(100)))
    holey, _ = with_holes(rng, clean, 0.05)
    baseline = fit_model("pca", clean, components=4).manifest["fit"]["eps_avg"]
    one = fit_masked("pca", holey, passes=1, components=4).manifest["fit"]
    three = fit_masked("pca", holey, passes=3, components=4).manifest["fit"]
    assert three["rmse"] <= one["rmse"] * (1 + 1e-6)
    assert three["eps_avg"] < 1.1 * baseline


def test_clean_data_is_fitted_once(rng):
    btf = random_btf(rng, lights=9)
    output = fit_masked("pca", btf, components=2)
    assert output.manifest["fit"]["masked"] == {"samples": 0, "texels": 0, "passes": 0}
    assert output.manifest["fit"]["eps_avg"] == pytest.approx(
        fit_model("pca", btf, components=2).manifest["fit"]["eps_avg"], rel=1e-6)


def test_cli_refuses_then_masks(rng, tmp_path):
    btf, valid = with_holes(rng, synthesize("stone", 8, seed=1), 0.02)
    save_btf(btf, tmp_path / "holes.npz")
    runner = CliRunner()
    refused = runner.invoke(main, ["-q", "fit", str(tmp_path / "holes.npz"), "--model", "pca",
                                   "-o", str(tmp_path / "out")])
    assert refused.exit_code != 0 and "--mask-nonfinite" in refused.output
    assert not (tmp_path / "out").exists()
    done = runner.invoke(main, ["-q", "fit", str(tmp_path / "holes.npz"), "--model", "laf",
                                "-o", str(tmp_path / "out"), "--mask-nonfinite", "--json",
                                "--starts", "1"])
    assert done.exit_code == 0, done.output
    summary = json.loads(done.output)
    assert summary["masked"]["samples"] == (~valid).sum()
    evaluated = runner.invoke(main, ["eval", str(tmp_path / "out"), str(tmp_path / "holes.npz"),
                                     "--mask-nonfinite", "--json"])
    assert evaluated.exit_code == 0, evaluated.output
    assert json.loads(evaluated.output)["eps_avg"] == pytest.approx(summary["eps_avg"],
                                                                    rel=1e-3)
