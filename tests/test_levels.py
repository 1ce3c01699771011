"""Mip levels: counted and checked in the output layer, made by each model's rule (PCA's
exactly the area-filtered model), written and read back, and evaluated by the GLSL runtime
at every level as the reference decoder of that level."""

import numpy as np
import pytest
from gl_support import check_compiles, context, render_tolerance

from btfcl.core.directions import ubo2003
from btfcl.core.errors import BtfclError, FormatError
from btfcl.core.resample import area_filtered
from btfcl.glsl.lights import Light
from btfcl.glsl.source import TARGETS, fragment_source, mesh_fragment_source, model_call
from btfcl.models import fit_model, load_model
from btfcl.output.levels import check_levels, halve, level_count
from btfcl.output.model import read_manifest, write_model
from btfcl.synth.render import synthesize

MODELS = {"pca": {"components": 5, "precision": "half"}, "lpca": {"clusters": 4, "components": 3,
                                             "training_texels": 0, "iterations": 6},
          "laf": {"lobes": 2, "starts": 1, "iterations": 20},
          "slaf": {"lobes": 1, "starts": 1, "iterations": 15},
          "rf": {"lobes": 1, "starts": 1, "iterations": 15}}


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """Each model with mip levels, on a material of 12 rows of 8 texels (levels 6 x 4 and
    3 x 2)."""
    folder = tmp_path_factory.mktemp("levels")
    data = synthesize("leather", 12, ubo2003(), seed=2)
    from btfcl import Btf

    data = Btf.from_array(data.to_array()[:, :, :, :8], data.views, data.lights)
    for model, options in MODELS.items():
        write_model(fit_model(model, data, mipmaps=True, **options), folder / model)
    return folder, data


def test_level_count_halves_while_both_sides_are_even():
    assert level_count(64, 64) == 6
    assert level_count(400, 400) == 4            # 25 x 25 is odd
    assert level_count(12, 8) == 2
    assert level_count(7, 8) == 0
    check_levels(2, 12, 8)
    with pytest.raises(BtfclError, match="0 to 2 mip levels"):
        check_levels(3, 12, 8)


def test_halve_is_the_area_average_of_each_block(rng):
    array = rng.random((3, 8, 12, 4))
    expected = np.einsum("ir,lrcn,jc->lijn", np.kron(np.eye(4), [0.5, 0.5]), array,
                         np.kron(np.eye(6), [0.5, 0.5]))
    np.testing.assert_allclose(halve(array), expected, rtol=0, atol=1e-15)


@pytest.mark.parametrize("model", list(MODELS))
def test_levels_are_written_read_and_counted(fitted, model):
    folder, _ = fitted
    manifest = read_manifest(folder / model)
    assert manifest["mip_levels"] == 2
    levels = manifest["fit"]["mip_levels"]
    assert [(lv["level"], lv["height"], lv["width"]) for lv in levels] == [(1, 6, 4), (2, 3, 2)]
    assert manifest["storage"]["mip_level_bytes"] > 0
    for level in range(3):
        decoder = load_model(folder / model, level)
        assert (decoder.height, decoder.width) == (12 >> level, 8 >> level)
    with pytest.raises(FormatError, match="levels 0 to 2"):
        load_model(folder / model, 3)


def test_pca_levels_are_the_area_filtered_model(fitted):
    """PCA is linear in its per-texel textures, so a level decodes to the area average of
    the level-0 model (tolerance: the textures' half or float rounding)."""
    folder, _ = fitted
    full = load_model(folder / "pca").measured(slice(0, 12), slice(0, 8))
    precision = read_manifest(folder / "pca")["fit"]["precision"]
    tolerance = (2e-3 if precision == "half" else 1e-6) * np.abs(full).max()
    for level in (1, 2):
        got = load_model(folder / "pca", level).measured(slice(0, 12 >> level),
                                                          slice(0, 8 >> level))
        n = 2 ** level
        expected = full.reshape(*full.shape[:2], 12 // n, n, 8 // n, n, 3).mean(axis=(3, 5))
        assert np.abs(got - expected).max() <= tolerance


@pytest.mark.parametrize("model", ["lpca", "laf", "slaf", "rf"])
def test_fitted_levels_model_the_area_filtered_data(fitted, model):
    """Levels of the non-linear models are fits of the area-filtered data: a level's error
    to those data is recorded, and is below the error of the nearest level-0 texel."""
    folder, data = fitted
    manifest = read_manifest(folder / model)
    for summary in manifest["fit"]["mip_levels"]:
        level = summary["level"]
        height, width = summary["height"], summary["width"]
        filtered = area_filtered(data, (height, width), {}).to_array()
        decoded = load_model(folder / model, level).measured(slice(0, height),
                                                              slice(0, width))
        nearest = load_model(folder / model).measured(slice(0, 12), slice(0, 8))
        nearest = nearest[:, :, ::2 ** level, ::2 ** level]
        assert np.abs(decoded - filtered).mean() < np.abs(nearest - filtered).mean()
        assert summary["rule"] == ("projected" if model == "lpca" else "refitted")


@pytest.mark.parametrize("model", list(MODELS))
def test_the_runtime_evaluates_every_level_as_its_reference(fitted, model):
    from btfcl.glsl.host import RuntimeModel

    folder, data = fitted
    runtime = RuntimeModel(context(), folder / model)
    view, light = np.array([0.3, -0.2, 0.93]), np.array([-0.45, 0.1, 0.89])
    view, light = view / np.linalg.norm(view), light / np.linalg.norm(light)
    for level in range(3):
        expected = load_model(folder / model, level).render(view, light)
        got = runtime.render(view, light, level)
        scale = max(float(data.to_array().max()), float(np.abs(expected).max()))
        assert got.shape == expected.shape
        assert np.abs(got - expected).max() <= render_tolerance(model, scale)
    runtime.release()


@pytest.mark.parametrize("model", list(MODELS))
def test_mipmap_filtering_at_half_size_shows_level_one(fitted, model):
    """The material's unit square on a target of half its texels a side: btf_lod is 1, so
    the mip filters show level 1, as the reference decoder of level 1 at each pixel."""
    from btfcl.glsl.host import RuntimeModel, pixel_uv, plane_reference

    folder, data = fitted
    runtime = RuntimeModel(context(), folder / model)
    decoder = load_model(folder / model, 1)
    lights = [Light((0.2, -0.4, 0.9), "directional", intensity=1.2)]
    camera = (0.3, -0.6, 1.4)
    uv = pixel_uv(decoder.width, decoder.height).reshape(-1, 2)
    expected = plane_reference(decoder, camera, lights, uv).reshape(decoder.height,
                                                                   decoder.width, 3)
    scale = max(float(data.to_array().max()), float(np.abs(expected).max()))
    pixels = (decoder.width, decoder.height)
    for filtering in ("mipmap", "trilinear"):
        got = runtime.render_plane(camera, lights, pixels, filtering)
        assert np.abs(got - expected).max() <= render_tolerance(model, scale)
    nearest = runtime.render_plane(camera, lights, pixels)            # level 0's texels
    assert np.abs(nearest - expected).max() > 10 * render_tolerance(model, scale)
    runtime.release()


@pytest.mark.parametrize("model", list(MODELS))
def test_mipmap_taps_average_the_footprint(fitted, model):
    """The unit square of 12 x 8 texels on a target of 2 x 12 pixels: a pixel covers 4 x 1
    texels, so the mip filters average 4 taps along u, each a texel of level 0 (with at most
    2 taps, 2 taps, each the level-1 texel covering its 2 x 2 half); on 2 x 6
    pixels (4 x 2 texels) 2 taps, each the level-1 texel covering its 2 x 2 half; on 16 x 4
    pixels (0.5 x 3 texels) with one tap at most, the mipmap filter's is the texel of level
    1 (the coarsest whose texels, 2 across, are no larger than the tap's 3: not the nearest
    level, 2, of texels 4 across); on 4 x 16 pixels (2 x 0.75 texels, under a texel across)
    2 taps of level 0; as the reference of
    those texels at the pixel's view (tap counts chosen so that no tap lies on a texel
    edge, where float32 and float64 may round apart)."""
    from btfcl.glsl.host import RuntimeModel, pixel_uv, plane_reference

    folder, data = fitted
    runtime = RuntimeModel(context(), folder / model)
    lights = [Light((0.2, -0.4, 0.9), "directional", intensity=1.2)]
    camera = (0.3, -0.6, 1.4)
    both, mipmap = ("mipmap", "trilinear"), ("mipmap",)
    for pixels, anisotropy, taps, level, filters in (
            ((2, 12), 4, 4, 0, both), ((2, 12), 2, 2, 1, both), ((2, 6), 4, 2, 1, both),
            ((16, 4), 1, 1, 1, mipmap), ((4, 16), 4, 2, 0, both)):
        decoder = load_model(folder / model, level)
        centres = pixel_uv(*pixels).reshape(-1, 2)
        position = np.c_[centres, np.zeros(len(centres))]
        offsets = [np.array([((t + 0.5) / taps - 0.5) / pixels[0], 0.0]) for t in range(taps)]
        expected = sum(plane_reference(decoder, camera, lights, centres + offset,
                                       position=position) for offset in offsets) / taps
        expected = expected.reshape(pixels[1], pixels[0], 3)
        scale = max(float(data.to_array().max()), float(np.abs(expected).max()))
        for filtering in filters:
            got = runtime.render_plane(camera, lights, pixels, filtering, anisotropy)
            assert np.abs(got - expected).max() <= render_tolerance(model, scale), \
                (filtering, pixels, anisotropy)
    runtime.release()


@pytest.mark.parametrize("model", list(MODELS))
def test_a_level_that_varies_from_pixel_to_pixel_is_each_pixel_s_own(fitted, model):
    """The model at a mip level that varies from pixel to pixel, as a filter's does: level
    (x + y) mod 3 at pixel (x, y) of a target of level 1's size equals, pixel by pixel, the
    renders of levels 0, 1 and 2 over the whole target. (llvmpipe answers a size query at
    such a level with another pixel's for some pixels, so the runtime finds every level's
    addresses from level 0's sizes: btf_level_address.)"""
    from btfcl.glsl.host import RuntimeModel

    folder, _ = fitted
    runtime = RuntimeModel(context(), folder / model)
    manifest = runtime.manifest
    source = fragment_source(manifest, "330", library=runtime.library, level=1)
    one = model_call(manifest, "btf_", "btf_view", "btf_light", level="1")
    assert source.count(one) == 1

    def at(level: str) -> str:
        call = model_call(manifest, "btf_", "btf_view", "btf_light", level=level)
        return source.replace(one, call)

    pixels = (runtime.width // 2, runtime.height // 2)
    view, light = (0.3, -0.2, 0.93), (-0.4, 0.1, 0.91)
    each = [runtime._render_source(at(str(level)), pixels, view, light) for level in range(3)]
    varying = at("(int(gl_FragCoord.x) + int(gl_FragCoord.y)) % 3")
    got = runtime._render_source(varying, pixels, view, light)
    y, x = np.mgrid[: pixels[1], : pixels[0]]
    chosen = (x + (pixels[1] - 1 - y)) % 3                # rows top to bottom
    expected = np.choose(chosen[..., None], each)
    assert len(np.unique(expected.reshape(-1, 3), axis=0)) > pixels[0]     # not a flat image
    np.testing.assert_array_equal(got, expected)
    runtime.release()


@pytest.mark.parametrize("target", list(TARGETS))
@pytest.mark.parametrize("model", list(MODELS))
def test_level_sources_compile_for_every_target(fitted, tmp_path, model, target):
    manifest = read_manifest(fitted[0] / model)
    check_compiles(fragment_source(manifest, target, level=2), target, tmp_path)
    for filtering in ("mipmap", "trilinear"):
        check_compiles(mesh_fragment_source(manifest, target, max_lights=2,
                                            filtering=filtering), target, tmp_path)
    with pytest.raises(BtfclError, match="levels 0 to 2"):
        fragment_source(manifest, target, level=3)


@pytest.mark.parametrize(("model", "edit", "message"), [
    ("laf", lambda m: m["textures"]["albedo"].pop("levels"), "2 mip levels expected"),
    ("laf", lambda m: m["textures"]["albedo"].update(levels=3), "2 mip levels expected"),
    ("rf", lambda m: m["textures"]["lookup_views"].update(levels=[[["x.exr"]]]),
     "0 mip levels expected"),
    ("laf", lambda m: m.update(mip_levels="two"), "mip_levels must be a whole number"),
    ("laf", lambda m: m.update(mip_levels=3), "0 to 2 mip levels"),
])
def test_a_manifest_with_wrong_levels_is_refused(fitted, tmp_path, model, edit, message):
    import json
    import shutil

    folder = tmp_path / model
    shutil.copytree(fitted[0] / model, folder)
    manifest = json.loads((folder / "manifest.json").read_text())
    edit(manifest)
    (folder / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(FormatError, match=message):
        load_model(folder)


def test_levels_beyond_half_precision_turn_an_auto_fit_to_float(fitted, monkeypatch):
    """A level too large for the half textures of level 0: an auto fit stores all as float,
    a fit asked for half says so."""
    import btfcl.models.driver as driver

    _, data = fitted
    original, asked = driver.add_levels, []

    def overflowing(spec, fitter, textures, precision):
        asked.append(precision)
        if precision != "float":
            raise driver.LevelOverflow("mip level 1 holds values beyond half precision")
        return original(spec, fitter, textures, precision)

    monkeypatch.setattr(driver, "add_levels", overflowing)
    output = fit_model("pca", data, components=2, mipmaps=True)
    assert asked[0] != "float" and asked[1:] == ["float"]   # auto's level-0 choice first
    assert output.manifest["fit"]["precision"] == "float"
    assert output.textures["eigen"].precision == "float"
    assert len(output.textures["eigen"].levels) == 2
    with pytest.raises(BtfclError, match="beyond half precision"):
        fit_model("pca", data, components=2, mipmaps=True, precision="half")


@pytest.mark.parametrize("resolution", [(6, 4), (3, 2), (5, 3), (12, 8)])
def test_area_filtering_by_blocks_and_by_weights_match_float64(rng, resolution, monkeypatch):
    """Whole-number factors take block means, others the weight matrices; both as the
    float64 einsum with area_weights, read in small blocks (tolerance: float32 rounding of
    values ~1)."""
    from conftest import random_directions

    import btfcl.core.resample as resample
    from btfcl import Btf
    from btfcl.core.resample import AreaFiltered, area_weights

    data = rng.random((3, 4, 12, 8, 3)).astype(np.float32)
    btf = Btf.from_array(data, random_directions(rng, 3), random_directions(rng, 4))
    height, width = resolution
    monkeypatch.setattr(resample, "READ_BYTES", 4096)          # a row or two at a time
    expected = np.einsum("ih,vlhwc,jw->vlijc", area_weights(12, height),
                         data.astype(np.float64), area_weights(8, width))
    got = AreaFiltered(btf, resolution).read(slice(0, height), slice(0, width))
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-6)


@pytest.mark.parametrize("model", list(MODELS))
def test_mipmap_filtering_under_a_texel_is_the_nearest_texel(fitted, model):
    """Magnified (every pixel's footprint under a texel), the mipmap filter's single tap at
    level 0 is the nearest texel."""
    from btfcl.glsl.host import RuntimeModel

    folder, _ = fitted
    runtime = RuntimeModel(context(), folder / model)
    lights = [Light((0.2, -0.4, 0.9), "directional", intensity=1.2)]
    pixels = (3 * runtime.width, 3 * runtime.height)
    nearest = runtime.render_plane((0.3, -0.6, 1.4), lights, pixels)
    mipmap = runtime.render_plane((0.3, -0.6, 1.4), lights, pixels, "mipmap")
    np.testing.assert_allclose(mipmap, nearest, rtol=1e-6, atol=1e-7 * np.abs(nearest).max())
    runtime.release()
