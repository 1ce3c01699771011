"""The GLSL runtime: sources compile for every target, and render what the decoder does."""

import numpy as np
import pytest
from gl_support import check_compiles, context, random_direction, render_tolerance, unit

from btfcl import Btf
from btfcl.core.directions import ubo2003, ubo2014
from btfcl.core.errors import BtfclError
from btfcl.glsl.lights import Light
from btfcl.glsl.source import TARGETS, defines, fragment_source, mesh_fragment_source
from btfcl.models import fit_model, load_model
from btfcl.output.model import read_manifest, write_model
from btfcl.synth.render import synthesize


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    """Models of a square UBO2003 material, of a non-square UBO2014 one, and a PCA whose
    Eigen-Textures span several texture arrays."""
    import btfcl.output.textures as textures

    folder = tmp_path_factory.mktemp("runtime")
    square = synthesize("leather", 12, ubo2003(), seed=4)
    wide = synthesize("stone", 7, ubo2014(), seed=1)
    wide = Btf.from_array(wide.to_array()[:, :, :, :5], wide.views, wide.lights)
    write_model(fit_model("pca", square, components=6), folder / "pca")
    write_model(fit_model("pca", square, components=6, precision="snorm8"), folder / "pca8")
    write_model(fit_model("lpca", square, clusters=5, components=3, training_texels=0,
                          iterations=8), folder / "lpca")
    write_model(fit_model("lpca", square, clusters=5, components=3, training_texels=0,
                          iterations=8, precision="snorm8"), folder / "lpca8")
    write_model(fit_model("pca", wide, components=5), folder / "pca_ubo2014")
    write_model(fit_model("lpca", wide, clusters=3, components=6, training_texels=0, iterations=5),
                folder / "lpca_ubo2014")
    for name in ("laf", "slaf", "rf"):          # shared-exponent colours, half-float lobes
        write_model(fit_model(name, square, lobes=2, starts=1, iterations=20,
                              precision="rgb9e5"), folder / name)
    write_model(fit_model("rf", wide, lobes=1, starts=1, iterations=10, precision="float"),
                folder / "rf_ubo2014")
    saved = textures.MAX_SIZE, textures.MAX_LAYERS
    # 81 x 7 slots of 12 x 12 texels, 16 per 48 x 48 layer, 12 layers an array: 3 arrays
    textures.MAX_SIZE, textures.MAX_LAYERS = 48, 12
    try:
        write_model(fit_model("pca", square, components=6), folder / "pca_arrays")
    finally:
        textures.MAX_SIZE, textures.MAX_LAYERS = saved
    return {"pca": folder / "pca", "pca8": folder / "pca8", "lpca": folder / "lpca",
            "lpca8": folder / "lpca8",
            "data": square,
            "pca_ubo2014": folder / "pca_ubo2014", "lpca_ubo2014": folder / "lpca_ubo2014",
            "wide": wide, "pca_arrays": folder / "pca_arrays",
            **{name: folder / name for name in ("laf", "slaf", "rf", "rf_ubo2014")}}


@pytest.mark.parametrize("target", list(TARGETS))
@pytest.mark.parametrize("model", ["pca", "lpca", "laf", "slaf", "rf"])
def test_sources_compile_for_every_target(outputs, tmp_path, model, target):
    check_compiles(fragment_source(read_manifest(outputs[model]), target), target, tmp_path)


@pytest.mark.parametrize("target", list(TARGETS))
@pytest.mark.parametrize("model", ["pca", "lpca", "laf", "slaf", "rf"])
def test_mesh_sources_compile_for_every_target(outputs, tmp_path, model, target):
    for filtering in ("nearest", "bilinear", "magnified"):
        check_compiles(mesh_fragment_source(read_manifest(outputs[model]), target, max_lights=4,
                                            srgb=target == "es300", filtering=filtering),
                       target, tmp_path)


LIGHTS = [Light((0.8, 0.9, 0.7), "point", (1.0, 0.8, 0.6), intensity=1.5),
          Light((-0.4, 0.2, 0.9), "directional", (0.3, 0.5, 1.0), intensity=0.7),
          Light((0.5, 0.5, -1.0), "directional")]                      # below: adds 0


@pytest.mark.parametrize("model", ["pca", "lpca", "laf", "slaf", "rf"])
def test_the_mesh_shader_sums_a_light_list_as_the_reference(outputs, model):
    from btfcl.glsl.host import RuntimeModel, pixel_uv, plane_reference

    runtime = RuntimeModel(context(), outputs[model])
    decoder = load_model(outputs[model])
    camera = (0.3, -0.6, 1.4)
    uv = pixel_uv(decoder.width, decoder.height).reshape(-1, 2)
    expected = plane_reference(decoder, camera, LIGHTS, uv).reshape(decoder.height,
                                                                   decoder.width, 3)
    got = runtime.render_plane(camera, LIGHTS)
    scale = max(float(outputs["data"].to_array().max()), float(np.abs(expected).max()))
    assert np.abs(got - expected).max() <= render_tolerance(model, scale)
    alone = runtime.render_plane(camera, LIGHTS[:1])
    assert np.abs(alone - got).max() > 100 * render_tolerance(model, scale)  # lights count
    runtime.release()


@pytest.mark.parametrize("model", ["pca", "lpca", "laf", "slaf", "rf"])
def test_bilinear_magnification_blends_the_four_texels_as_the_reference(outputs, model,
                                                                        rng):
    from btfcl.glsl.host import RuntimeModel, pixel_uv, plane_reference

    runtime = RuntimeModel(context(), outputs[model])
    decoder = load_model(outputs[model])
    camera, pixels = (0.4, 0.3, 2.0), (3 * decoder.width + 1, 3 * decoder.height - 1)
    filtered = runtime.render_plane(camera, LIGHTS[:2], pixels, filtering="bilinear")
    nearest = runtime.render_plane(camera, LIGHTS[:2], pixels)
    uv = pixel_uv(*pixels)
    picks = rng.choice(pixels[0] * pixels[1], 40, replace=False)   # the reference is slow
    rows, cols = np.unravel_index(picks, (pixels[1], pixels[0]))
    scale = max(float(outputs["data"].to_array().max()), float(np.abs(filtered).max()))
    for mode, image in (("bilinear", filtered), ("nearest", nearest)):
        expected = plane_reference(decoder, camera, LIGHTS[:2], uv[rows, cols], mode)
        assert np.abs(image[rows, cols] - expected).max() <= render_tolerance(model, scale)
    assert np.abs(filtered - nearest).max() > 100 * render_tolerance(model, scale)
    runtime.release()


def test_a_tiled_plane_in_perspective_is_shaded_as_the_reference(outputs, rng):
    from btfcl.glsl.host import PlaneView, RuntimeModel, plane_reference

    runtime = RuntimeModel(context(), outputs["pca"])
    decoder = load_model(outputs["pca"])
    view, pixels = PlaneView(camera=(0.3, -2.5, 0.8), tiles=3.0, extent=1.5), (96, 64)
    image = runtime.render_view(view, LIGHTS[:2], pixels, filtering="bilinear")
    covered = np.argwhere(image[..., 3] == 1.0)
    assert 0.2 < len(covered) / (pixels[0] * pixels[1]) < 0.95      # plane and sky
    rows, cols = covered[rng.choice(len(covered), 30, replace=False)].T
    # each pixel centre's ray, unprojected with the same matrix, meets the plane at
    inverse = np.linalg.inv(view.matrix(pixels))
    ndc = np.stack([(cols + 0.5) / pixels[0] * 2 - 1, 1 - (rows + 0.5) / pixels[1] * 2], -1)
    near, far = (inverse @ np.c_[ndc, np.full(len(ndc), z), np.ones(len(ndc))].T
                 for z in (-1.0, 1.0))
    near, far = (near[:3] / near[3]).T, (far[:3] / far[3]).T
    position = near + (far - near) * (-near[:, 2:] / (far[:, 2:] - near[:, 2:]))
    uv = (position[:, :2] / view.extent + 1) / 2 * view.tiles
    expected = plane_reference(decoder, view.camera, LIGHTS[:2], uv, "bilinear", position)
    scale = max(float(outputs["data"].to_array().max()), float(np.abs(expected).max()))
    # bilinear filtering is continuous, so float32 varyings move the result only slightly
    assert np.abs(image[rows, cols, :3] - expected).max() <= render_tolerance("pca", scale)
    runtime.release()


@pytest.mark.parametrize("model", ["pca", "rf"])
def test_magnified_filtering_is_bilinear_up_close_and_nearest_far_away(outputs, model):
    from btfcl.glsl.host import RuntimeModel

    runtime = RuntimeModel(context(), outputs[model])
    w, h = runtime.width, runtime.height
    for pixels, same_as in (((3 * w, 3 * h), "bilinear"), ((w // 3, h // 3), "nearest")):
        auto = runtime.render_plane((0.4, 0.3, 2.0), LIGHTS[:2], pixels, filtering="magnified")
        fixed = runtime.render_plane((0.4, 0.3, 2.0), LIGHTS[:2], pixels, filtering=same_as)
        np.testing.assert_array_equal(auto, fixed)
    runtime.release()


def test_bilinear_corners_wrap_and_sum_to_one(rng):
    from btfcl.glsl.filtering import bilinear_corners, texel_of

    uv = rng.uniform(-2, 2, (500, 2))
    corners, weights = bilinear_corners(uv, (7, 5))
    np.testing.assert_allclose(weights.sum(axis=1), 1.0)
    # each weight belongs to its corner: they interpolate the sample point itself
    np.testing.assert_allclose((weights[..., None] * corners).sum(axis=1), uv, atol=1e-12)
    assert np.all(weights >= 0)
    rows, cols = texel_of(corners, (7, 5))
    # the corners are the texel holding uv's nearest centre and its +u / +v neighbours
    base_rows, base_cols = rows[:, 0], cols[:, 0]
    np.testing.assert_array_equal(cols[:, 1], (base_cols + 1) % 7)
    np.testing.assert_array_equal(rows[:, 2], (base_rows - 1) % 5)     # +v is a row up
    centre = (np.floor(uv * [7, 5] - 0.5) + 0.5) / [7, 5]
    np.testing.assert_allclose(corners[:, 0], centre)


def test_snippets_declare_no_resources_and_no_version():
    from btfcl.core.resources import glsl_dir

    for path in glsl_dir().glob("*.glsl"):
        text = path.read_text()
        assert "#version" not in text and "precision " not in text
        depth = 0                       # braces and parentheses: 0 at global scope
        for line in (raw.split("//")[0] for raw in text.splitlines()):
            if depth == 0:
                assert not line.lstrip().startswith(("uniform", "in ", "out ", "layout",
                                                     "buffer")), f"{path.name}: {line}"
            depth += sum(line.count(c) for c in "({") - sum(line.count(c) for c in ")}")
        assert "#ifndef BTF_" in text and "#endif  // BTF_" in text


@pytest.mark.parametrize(("model", "data"), [
    ("pca", "data"), ("pca8", "data"), ("lpca", "data"), ("lpca8", "data"),
    ("pca_ubo2014", "wide"),
    ("lpca_ubo2014", "wide"),
    ("pca_arrays", "data"), ("laf", "data"), ("slaf", "data"), ("rf", "data"),
    ("rf_ubo2014", "wide")])
def test_gpu_rendering_matches_the_reference_decoder(outputs, model, data, rng):
    from btfcl.glsl.host import RuntimeModel

    if model == "pca_arrays":
        assert len(read_manifest(outputs[model])["textures"]["eigen"]["files"]) == 3
    runtime = RuntimeModel(context(), outputs[model])
    decoder = load_model(outputs[model])
    d = decoder.views
    pairs = [(d.vectors[0], d.vectors[0]), (d.vectors[30], d.vectors[61 % len(d)]),
             (unit([0.9, 0.1, 0.2]), unit([0.2, 0.97, 0.1])),        # outside the hull
             (unit([0.1, 0.0, -1.0]), unit([0.3, 0.2, 0.9])),         # view below horizon
             # a light 86 degrees from the normal, where an RF lobe of this fit decoded to
             # 8e172 before lobes took directions within the measured elevation
             (unit([-0.455, -0.579, 0.677]), unit([-0.096, 0.993, 0.073]))]
    for _ in range(4):                                                # between measured ones
        pairs.append((random_direction(rng), random_direction(rng)))
    data_range = float(outputs[data].to_array().max())
    for view, light in pairs:
        expected = decoder.render(view, light)
        got = runtime.render(view, light)
        assert got.shape == expected.shape == (decoder.height, decoder.width, 3)
        scale = max(data_range, float(np.abs(expected).max()))
        kind = model.split("_")[0].removesuffix("8")
        assert np.abs(got - expected).max() <= render_tolerance(kind, scale)
    below = runtime.render(d.vectors[5], unit([0.5, 0.5, -0.2]))
    assert np.all(below == 0)
    runtime.release()


def test_unknown_target_is_refused(outputs):
    with pytest.raises(BtfclError, match="unknown GLSL target 'gles2'"):
        fragment_source(read_manifest(outputs["pca"]), "gles2")


def test_quotient_divides_exactly_without_integer_division():
    """btf_quotient (btf_texture.glsl) against integer division, at multiples of the divisor
    and one either side (where a float quotient rounds across) up to quotients of 2^22."""
    from btfcl.core.resources import glsl_dir

    rng = np.random.default_rng(7)
    divisors = np.r_[1, 2, 3, 7, 64, 81, 1000, 4096, rng.integers(1, 5000, 40)]
    quotients = np.r_[0, 1, 2, 255, 2 ** 16 + 1, 2 ** 22 - 1, rng.integers(0, 2 ** 22, 42)]
    b, q = np.meshgrid(divisors, quotients)
    a = (b * q)[..., None] + np.array([-1, 0, 1])
    b = np.broadcast_to(b[..., None], a.shape)
    keep = (a >= 0) & (a < 2 ** 31) & (a // b < 2 ** 22)
    pairs = np.c_[a[keep], b[keep]].astype(np.int32)
    width = 128
    pairs = np.concatenate([pairs, np.ones((-len(pairs) % width, 2), np.int32)])
    height = len(pairs) // width
    ctx = context()
    program = ctx.program(
        vertex_shader="#version 330 core\nin vec2 position;\nvoid main() "
                      "{ gl_Position = vec4(position, 0.0, 1.0); }\n",
        fragment_shader="#version 330 core\n" + (glsl_dir() / "btf_texture.glsl").read_text()
        + "uniform isampler2D pairs;\nout vec4 result;\nvoid main() {\n"
          "    ivec2 ab = texelFetch(pairs, ivec2(gl_FragCoord.xy), 0).rg;\n"
          "    result = vec4(float(btf_quotient(ab.x, ab.y)), float(ab.x / ab.y), 0.0, 1.0);\n"
          "}\n")
    texture = ctx.texture((width, height), 2, pairs.tobytes(), dtype="i4")
    texture.use(0)
    program["pairs"].value = 0
    quad = ctx.buffer(np.array([-1, -1, 1, -1, -1, 1, 1, 1], "f4").tobytes())
    vao = ctx.vertex_array(program, [(quad, "2f", "position")])
    target = ctx.texture((width, height), 4, dtype="f4")
    framebuffer = ctx.framebuffer(color_attachments=[target])
    framebuffer.use()
    vao.render(mode=ctx.TRIANGLE_STRIP)
    got = np.frombuffer(framebuffer.read(components=4, dtype="f4"), "f4").reshape(-1, 4)
    for resource in (vao, quad, framebuffer, target, texture, program):
        resource.release()
    np.testing.assert_array_equal(got[:, 0], pairs[:, 0] // pairs[:, 1])
    np.testing.assert_array_equal(got[:, 0], got[:, 1])


@pytest.mark.parametrize("model", ["laf", "slaf", "rf"])
def test_a_library_bounds_the_lobe_loops_at_its_largest_material(outputs, model):
    """A scene library whose BTF_MAX_LOBES exceeds a material's lobes renders it as the
    material's own shader does; one below them is refused by name."""
    from btfcl.glsl.host import RuntimeModel
    from btfcl.glsl.library import scene_library

    manifest = read_manifest(outputs[model])
    assert "#define BTF_MAX_LOBES 2" in defines(manifest)
    view, light = unit([0.3, -0.2, 0.93]), unit([-0.45, 0.1, 0.89])
    own = RuntimeModel(context(), outputs[model])
    wide = RuntimeModel(context(), outputs[model], scene_library({model}, {"BTF_MAX_LOBES": 4}))
    np.testing.assert_allclose(wide.render(view, light), own.render(view, light), rtol=1e-6,
                               atol=1e-7)
    for runtime in (own, wide):
        runtime.release()
    with pytest.raises(BtfclError, match="BTF_MAX_LOBES is 1; the material has lobe_count 2"):
        fragment_source(manifest, library=scene_library({model}, {"BTF_MAX_LOBES": 1}))
    assert "#define BTF_MEASURED_THETA 75" in defines(manifest)
    for other in (60, 80):           # an elevation other than the material's, either way
        with pytest.raises(BtfclError, match=f"BTF_MEASURED_THETA is {other}; the material "
                                             "has 75"):
            fragment_source(manifest,
                            library=scene_library({model}, {"BTF_MEASURED_THETA": other}))


def test_the_lobe_bound_defaults_to_the_most_lobes_a_fit_takes():
    from btfcl.core.resources import glsl_dir
    from btfcl.models.lobes import MAX_LOBES

    text = (glsl_dir() / "btf_laf.glsl").read_text()
    assert f"#define BTF_MAX_LOBES {MAX_LOBES}\n" in text
    assert f"BTF_MAX_LOBES > {MAX_LOBES}" in text


def test_level_filters_refuse_a_library_without_the_taps_functions(outputs):
    from btfcl.glsl.library import scene_library

    manifest = read_manifest(outputs["laf"])
    old = scene_library({"laf"}).replace("btf_laf_taps(", "btf_laf_old(")
    with pytest.raises(BtfclError, match="no btf_laf_taps, which the mipmap filter calls"):
        mesh_fragment_source(manifest, library=old, filtering="mipmap")
    mesh_fragment_source(manifest, library=old, filtering="nearest")


def test_bad_requests_to_the_runtime_are_named(outputs):
    from btfcl.core.errors import DirectionError
    from btfcl.glsl.host import PlaneView, RuntimeModel
    from btfcl.glsl.library import scene_library

    manifest = read_manifest(outputs["laf"])
    with pytest.raises(BtfclError, match="the scene library has no btf_laf, which a laf "
                                         "output needs"):
        fragment_source(manifest, library=scene_library({"pca"}))
    with pytest.raises(BtfclError, match="anisotropy must be between 1 and 16 taps, not 0"):
        mesh_fragment_source(manifest, filtering="mipmap", anisotropy=0)
    runtime = RuntimeModel(context(), outputs["laf"])
    with pytest.raises(DirectionError, match="view must be 3 finite numbers"):
        runtime.render((0, 0), (0, 0, 1))
    with pytest.raises(BtfclError, match=r"pixels must be a width and a height of at least "
                                         r"1, not \(0, 8\)"):
        runtime.render_plane((0.3, 0.2, 1.5), [Light((0, 0, 1), "directional")], (0, 8))
    with pytest.raises(DirectionError, match="the view from the camera to the target .* has "
                                             "no direction"):
        PlaneView((0.0, 0.0, 0.0)).matrix((8, 8))
    runtime.release()
