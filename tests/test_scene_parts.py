"""The pieces of a scene build: reachable directions, the filtered and restricted source,
auto's choice and byte prediction, and the trimmed GLSL library."""

import numpy as np
import pytest

from btfcl import Btf
from btfcl.core.colorspace import luminance
from btfcl.core.directions import angles_to_vectors, ubo2003, ubo2014
from btfcl.core.errors import BtfclError, ShapeError
from btfcl.core.resample import area_weights
from btfcl.glsl.library import scene_library, segments
from btfcl.models import fit_model
from btfcl.scene import auto
from btfcl.scene.directions import cone_samples, restricted, used_indices
from btfcl.scene.manifest import Directions
from btfcl.scene.sources import SceneSource
from btfcl.synth.render import synthesize


def random_directions(rng, count, cone_deg=None):
    theta = rng.uniform(0, 85 if cone_deg is None else cone_deg, count)
    return angles_to_vectors(theta, rng.uniform(0, 360, count))


@pytest.mark.parametrize("directions", [ubo2003(), ubo2014()], ids=["ubo2003", "ubo2014"])
def test_restricted_sets_interpolate_reachable_directions_exactly(directions, rng):
    """Within the scene's directions, the restricted set blends the same measured directions
    with the same weights as the full set, by the exact and the lookup procedure."""
    lights = tuple((float(t), float(p)) for t, p in zip(rng.uniform(0, 80, 3),
                                                          rng.uniform(0, 360, 3), strict=True))
    cone = float(rng.uniform(10, 60))
    for usage, queries in ((Directions("fixed", fixed=lights),
                            angles_to_vectors(*np.array(lights).T)),
                           (Directions("cone", cone_deg=cone), random_directions(rng, 300, cone))):
        keep = used_indices(directions, usage)
        assert 3 <= len(keep) < len(directions)
        subset = restricted(directions, keep)
        for procedure in ("vertex_weights", "lookup_weights"):
            full_ids, full_w = getattr(directions.triangulation, procedure)(queries)
            sub_ids, sub_w = getattr(subset.triangulation, procedure)(queries)
            dense_full = np.zeros((len(queries), len(directions)))
            dense_sub = np.zeros_like(dense_full)
            np.add.at(dense_full, (np.arange(len(queries))[:, None], full_ids), full_w)
            np.add.at(dense_sub, (np.arange(len(queries))[:, None], keep[sub_ids]), sub_w)
            np.testing.assert_allclose(dense_sub, dense_full, atol=1e-12)


def test_cone_samples_lie_in_the_cone_and_cover_it(rng):
    axis = (float(rng.uniform(0, 60)), float(rng.uniform(0, 360)))
    samples = cone_samples(25.0, axis)
    centre = angles_to_vectors(np.array([axis[0]]), np.array([axis[1]]))[0]
    angles = np.degrees(np.arccos(np.clip(samples @ centre, -1, 1)))
    assert angles.max() <= 25.0 + 1e-9
    assert np.all(samples[:, 2] > 0)
    # every direction of a cone around the normal is within a degree of a sample
    probes = random_directions(rng, 200, 25.0)
    nearest = np.degrees(np.arccos(np.clip(np.max(
        probes @ cone_samples(25.0, (0.0, 0.0)).T, axis=1), -1, 1)))
    assert nearest.max() < 1.0
    assert len(used_indices(ubo2003(), Directions())) == 81
    below = Directions("cone", cone_deg=10.0, axis=(89.0, 0.0))
    assert len(used_indices(ubo2003(), below)) > 0        # grazing, partly above


def test_area_weights_are_a_box_filter():
    w = area_weights(5, 2)
    np.testing.assert_allclose(w, [[0.4, 0.4, 0.2, 0, 0], [0, 0, 0.2, 0.4, 0.4]])
    np.testing.assert_allclose(area_weights(4, 4), np.eye(4))
    with pytest.raises(ShapeError, match="cannot filter 3 texels down to 4"):
        area_weights(3, 4)


@pytest.mark.parametrize("luminance_only", [False, True])
@pytest.mark.parametrize("resolution", [(5, 4), (13, 11)])
@pytest.mark.parametrize("read_texels", [1000, 7])
def test_scene_source_matches_a_float64_reference(rng, monkeypatch, luminance_only,
                                                  resolution, read_texels):
    """Restriction, area filtering and luminance, tile by tile and read in blocks of a few
    texels, against the whole-array float64 computation (tolerance: float32 rounding of
    values ~1)."""
    import btfcl.core.resample as resample

    monkeypatch.setattr(resample, "READ_BYTES", read_texels * 81 * 81 * 12)
    d = ubo2003()
    data = rng.random((81, 81, 13, 11, 3)).astype(np.float32)
    btf = Btf.from_array(data, d, d)
    views = np.sort(rng.choice(81, 9, replace=False))
    lights = np.sort(rng.choice(81, 5, replace=False))
    height, width = resolution
    source = SceneSource(btf, views, lights, resolution, luminance_only)
    expected = data[views][:, lights].astype(np.float64)
    if luminance_only:
        expected = np.repeat(luminance(expected)[..., None], 3, axis=-1)
    expected = np.einsum("ih,vlhwc,jw->vlijc", area_weights(13, height), expected,
                         area_weights(11, width))
    got = np.concatenate([np.concatenate([source.read(slice(r, min(r + 2, height)),
                                                      slice(c, min(c + 3, width)))
                                          for c in range(0, width, 3)], axis=3)
                          for r in range(0, height, 2)], axis=2)
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-6)
    with pytest.raises(ShapeError, match="exceeds the source's 13 x 11"):
        SceneSource(btf, views, lights, (14, 4))


def trial(model, eps, size, operations=10):
    return auto.Trial(model, {"lobes": 1} if model == "laf" else {"components": size},
                      eps, size * 1000, operations)


def test_choose_takes_the_fewest_bytes_meeting_the_target():
    trials = [trial("pca", 0.05, 8), trial("pca", 0.09, 4), trial("laf", 0.09, 4, 5),
              trial("pca", 0.2, 2)]
    best, why = auto.choose(trials, 0.1, None)
    assert best is trials[2] and "<= target 0.1" in why           # tie on bytes: fewer ops
    best, why = auto.choose(trials, 0.01, None)
    assert best is trials[0] and "no candidate reaches eps 0.01" in why
    best, why = auto.choose(trials, None, 5000)
    assert best.eps_avg == 0.09 and "within" in why
    with pytest.raises(BtfclError, match="no candidate fits the budget"):
        auto.choose(trials, 0.1, 100)


def test_a_shared_budget_gives_up_the_least_accuracy_per_byte():
    a = [trial("pca", 0.05, 8), trial("pca", 0.06, 4)]       # 4000 bytes for +0.01
    b = [trial("pca", 0.05, 8), trial("pca", 0.30, 4)]       # 4000 bytes for +0.25
    chosen = auto.share_budget({"a": a[0], "b": b[0]}, {"a": a, "b": b}, 12000)
    assert chosen["a"] is a[1] and chosen["b"] is b[0]
    with pytest.raises(BtfclError, match="need at least"):
        auto.share_budget({"a": a[0], "b": b[0]}, {"a": a, "b": b}, 7000)


def test_predicted_bytes_equal_a_fit_at_the_scene_size():
    big = synthesize("stone", 12, ubo2003(), seed=3)
    sample = auto.texel_sample(big, 16, seed=1)
    assert (sample.height, sample.width) == (4, 4)
    values = big.to_array().reshape(81, 81, 144, 3)
    picked = sample.to_array().reshape(81, 81, 16, 3)
    for texel in range(16):                       # every sampled texel is one of the source's
        assert np.any(np.all(values == picked[:, :, texel:texel + 1], axis=(0, 1, 3)))
    trial_output = fit_model("pca", sample, components=4, precision="float")
    full_output = fit_model("pca", big, components=4, precision="float")
    assert auto.bytes_at(trial_output.textures, 12, 12) == sum(
        t.nbytes for t in full_output.textures.values())


def test_glsl_segments_keep_comments_with_their_function():
    parts = segments("// a\nint x;\n// helper\nfloat btf_a(float v) {\n    return v;\n}\n")
    assert [p.name for p in parts] == ["", "", "btf_a"]
    assert parts[2].lines[0] == "// helper" and parts[2].lines[-1] == "}"


def test_the_library_keeps_only_what_the_models_reach():
    laf = scene_library({"laf"})
    assert "btf_laf(" in laf and "btf_slaf(" not in laf and "btf_rf(" not in laf
    assert "btf_direction_weights" not in laf and "btf_parabolic" not in laf
    both = scene_library({"laf", "pca"}, {"BTF_PCA_ARRAYS": 2})
    assert "#define BTF_PCA_ARRAYS 2" in both and "btf_direction_weights(" in both
    assert "btf_lpca(" not in both and both.count("ivec2 btf_texel(") == 1
    code = [line for line in both.splitlines() if not line.lstrip().startswith("//")]
    assert not any(line.startswith(("uniform", "layout", "in ", "out ")) for line in code)


def test_snippet_lists_merge_in_an_order_every_model_keeps(tmp_path):
    from btfcl.glsl.library import _include_order

    t, d, a, b = (tmp_path / name for name in ("t", "d", "a", "b"))
    assert _include_order([[t, a], [t, d, a, b]]) == [t, d, a, b]
    with pytest.raises(BtfclError, match="contradicting"):
        _include_order([[t, a, d], [t, d, a]])


def test_a_library_defines_each_macro_at_its_largest_material():
    from btfcl.glsl.library import scene_macros

    def measured(views: list[float], lights: list[float]) -> dict:
        return {"views": {"theta_deg": views}, "lights": {"theta_deg": lights}}

    manifests = [{"model": "laf", "parameters": {"lobes": 1}, **measured([0, 80.2], [0, 72.5])},
                 {"model": "rf", "parameters": {"lobes": 3}, **measured([0, 60], [0, 80.2])},
                 {"model": "pca", "textures": {"eigen": {"files": ["a.exr", "b.exr"]}}}]
    macros = scene_macros(manifests)
    assert macros == {"BTF_MAX_LOBES": 3, "BTF_PCA_ARRAYS": 2, "BTF_MEASURED_THETA": 81}
    library = scene_library({"laf", "rf", "pca"}, macros)
    assert "#define BTF_MAX_LOBES 3" in library and "#define BTF_PCA_ARRAYS 2" in library
    assert "#define BTF_MEASURED_THETA 81" in library
    # one library takes one elevation: materials measured up to others are refused
    manifests[0].update(measured([0, 75], [0, 75]))
    with pytest.raises(BtfclError, match="need BTF_MEASURED_THETA 75 and 81: one scene library"):
        scene_macros(manifests)
    assert "BTF_MAX_LOBES" not in scene_library({"pca"}, scene_macros(manifests[2:]))
