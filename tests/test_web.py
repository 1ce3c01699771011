"""The web export (btfcl web) and the three.js host in a real browser: headless Chromium
renders every model texel by texel through three.js and the exported GLSL ES 3.0 shaders,
and the pixels read back from a float target equal the NumPy reference decoder."""

import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from gl_support import IN_CI, random_direction, unit

from btfcl.cli import main
from btfcl.core.directions import ubo2003
from btfcl.core.errors import BtfclError
from btfcl.glsl.web import INDEX, export_web
from btfcl.models import fit_model, load_model
from btfcl.output.model import write_model
from btfcl.synth.render import synthesize

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples" / "web"))
import browser  # examples/web/browser.py

MODELS = {"laf": {"lobes": 2, "starts": 1, "iterations": 20, "precision": "rgb9e5"},
          "slaf": {"lobes": 2, "starts": 1, "iterations": 20, "precision": "rgb9e5"},
          "rf": {"lobes": 2, "starts": 1, "iterations": 20, "precision": "float"},
          "pca": {"components": 6},
          "lpca": {"clusters": 5, "components": 3, "training_texels": 0, "iterations": 8},
          "pca8": {"model": "pca", "components": 6, "precision": "snorm8"},  # 8-bit
          "lpca8": {"model": "lpca", "clusters": 5, "components": 3, "training_texels": 0,
                    "iterations": 8, "precision": "snorm8"},                # 8-bit
          # shared-exponent albedos uploaded as RGB9_E5 (with mip levels they go as half)
          "rf9": {"model": "rf", "lobes": 2, "starts": 1, "iterations": 20,
                  "precision": "rgb9e5", "mipmaps": False}}
LEVELLED = [name for name, options in MODELS.items() if options.get("mipmaps", True)]
TOLERANCE = 2e-3          # of the data range: the runtime's goal


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    folder = tmp_path_factory.mktemp("web")
    data = synthesize("leather", 12, ubo2003(), seed=4)
    outputs = {}
    for name, options in MODELS.items():
        outputs[name] = folder / name
        options = {"mipmaps": True, **options}
        write_model(fit_model(options.pop("model", name), data, **options), outputs[name])
    return {"data": data, "outputs": outputs, "export": folder / "export"}


@pytest.fixture(scope="module")
def exported(fitted):
    export_web(fitted["outputs"], fitted["export"], max_lights=4)
    return fitted


@pytest.fixture(scope="module")
def page(exported):
    reason = browser.missing()
    if reason:
        if IN_CI:
            pytest.fail(f"the browser tests must run in CI: {reason}")
        pytest.skip(reason)
    with browser.serve(exported["export"]) as url, browser.chromium() as driver:
        yield driver, url


def test_the_export_lists_every_texture_with_its_bytes(exported):
    index = json.loads((exported["export"] / INDEX).read_text())
    assert [m["name"] for m in index["materials"]] == list(MODELS)
    formats = {(m["name"], s["uniform"]): s["arrays"][0]["format"]
               for m in index["materials"] for s in m["samplers"]}
    assert formats["rf9", "btf_albedo"] == "rgb9e5"          # no levels: RGB9_E5 words
    assert formats["laf", "btf_albedo"] == "rgba16f"         # levels: three.js wants RGBA
    for material in index["materials"]:
        manifest = load_model(exported["outputs"][material["name"]]).manifest
        assert material["uniforms"]["btf_size"] == [manifest["width"], manifest["height"]]
        for sampler in material["samplers"]:
            for array in sampler["arrays"]:
                channels = 1 if array["format"] in ("r32ui", "r16ui", "rgb9e5") else 4
                item = {"rgba16f": 2, "r16ui": 2, "rgba8snorm": 1}.get(array["format"], 4)
                size = (exported["export"] / array["file"]).stat().st_size
                assert size == array["width"] * array["height"] * array["layers"] * channels * item
        for file in material["shaders"].values():
            assert (exported["export"] / file).read_text().startswith("#version 300 es")


def test_the_texture_files_hold_the_textures_row_by_row(exported):
    from btfcl.output.model import read_manifest, read_textures

    index = json.loads((exported["export"] / INDEX).read_text())
    dtypes = {"rgba16f": "<f2", "rgba32f": "<f4", "r32ui": "<u4", "r16ui": "<u2",
              "rgba8snorm": "i1", "rgb9e5": "<u4"}
    for material in index["materials"]:
        output = exported["outputs"][material["name"]]
        textures = read_textures(output, read_manifest(output))
        for sampler in material["samplers"]:
            texture = textures[sampler["uniform"].removeprefix("btf_")]
            for entry, array in zip(sampler["arrays"], texture.arrays, strict=True):
                raw = np.fromfile(exported["export"] / entry["file"], dtypes[entry["format"]])
                raw = raw.reshape(entry["layers"], entry["height"], entry["width"], -1)
                if entry["format"] == "rgb9e5":        # mantissas of 9 bits, 5-bit exponent
                    words = raw[..., 0].astype(np.int64)
                    raw = np.stack([(words >> shift) & 511 for shift in (0, 9, 18)], -1) \
                        * 2.0 ** ((words >> 27) - 24)[..., None]
                channels = array.shape[-1]
                np.testing.assert_array_equal(raw[..., :channels], array[..., :channels])
                if raw.shape[-1] == 4 and channels < 4:                  # padded alpha 1
                    assert np.all(raw[..., channels:] == (127 if raw.dtype == np.int8 else 1))


def test_the_command_exports_outputs_and_refuses_clashing_names(fitted, tmp_path):
    runner = CliRunner()
    result = runner.invoke(main, ["web", str(fitted["outputs"]["laf"]),
                                  str(fitted["outputs"]["pca"]), "-o", str(tmp_path / "w")])
    assert result.exit_code == 0, result.output
    assert "2 materials (laf laf, pca pca)" in result.output
    clash = runner.invoke(main, ["web", str(fitted["outputs"]["laf"]),
                                 str(fitted["outputs"]["laf"]), "-o", str(tmp_path / "x")])
    assert clash.exit_code != 0 and "two materials are named 'laf'" in clash.output


def test_exporting_something_that_is_not_a_model_names_it(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(BtfclError, match="empty"):
        export_web({"empty": tmp_path / "empty"}, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    for name in ("../up", "a#b", ".hidden", ""):
        with pytest.raises(BtfclError, match="use letters, digits"):
            export_web({name: tmp_path / "empty"}, tmp_path / "out")


def _ready(driver, url: str, page_name: str) -> list[str]:
    driver.get(f"{url}/{page_name}?export=export/")
    names = driver.execute_async_script(
        "const done = arguments[arguments.length - 1];"
        "window.btfclReady.then(done, (e) => done('error: ' + e.message));")
    assert isinstance(names, list), names
    return names


@pytest.mark.parametrize("model", list(MODELS))
def test_three_js_in_chromium_renders_what_the_decoder_does(page, exported, model, rng):
    driver, url = page
    assert model in _ready(driver, url, "probe.html")
    decoder = load_model(exported["outputs"][model])
    d = decoder.views
    pairs = [(d.vectors[0], d.vectors[0]), (d.vectors[30], d.vectors[61]),
             (unit([-0.455, -0.579, 0.677]), unit([-0.096, 0.993, 0.073])),  # an 86-degree light
             (unit([0.1, 0.0, -1.0]), unit([0.3, 0.2, 0.9]))]                 # view below horizon
    for _ in range(3):                                  # between measured directions
        pairs.append((random_direction(rng), random_direction(rng)))
    data_range = float(exported["data"].to_array().max())
    for view, light in pairs:
        pixels = driver.execute_script("return window.btfclProbe(...arguments);", model,
                                       [float(x) for x in view], [float(x) for x in light])
        got = np.array(pixels, np.float64).reshape(decoder.height, decoder.width, 4)
        got = got[::-1, :, :3]                          # GL rows bottom to top
        expected = decoder.render(view, light)
        assert np.abs(got - expected).max() <= TOLERANCE * data_range, (view, light)


@pytest.mark.parametrize("model", list(MODELS))
def test_three_js_meshes_are_lit_as_the_reference(page, exported, model):
    from btfcl.glsl.host import pixel_uv, plane_reference
    from btfcl.glsl.lights import Light

    driver, url = page
    assert model in _ready(driver, url, "probe.html")
    decoder = load_model(exported["outputs"][model])
    eye = (0.3, -0.6, 1.4)
    lights = [Light((0.8, 0.9, 0.7), "point", (1.0, 0.8, 0.6), intensity=1.5),
              Light((-0.4, 0.2, 0.9), "directional", (0.3, 0.5, 1.0), intensity=0.7)]
    pixels = driver.execute_script("return window.btfclProbeMesh(...arguments);", model,
                                   list(eye), [[list(li.vector), list(li.rgb)] for li in lights])
    got = np.array(pixels, np.float64).reshape(decoder.height, decoder.width, 4)[::-1, :, :3]
    uv = pixel_uv(decoder.width, decoder.height).reshape(-1, 2)
    # one pixel a texel: the export's trilinear mesh shader reads the nearest texel of level 0
    expected = plane_reference(decoder, eye, lights, uv).reshape(got.shape)
    data_range = float(exported["data"].to_array().max())
    assert np.abs(got - expected).max() <= TOLERANCE * data_range


@pytest.mark.parametrize("model", LEVELLED)
def test_three_js_uploads_the_mip_levels_the_mesh_shader_blends(page, exported, model):
    """On a target of one pixel per texel of level 1, the export's trilinear mesh shader
    shows level 1 (btf_lod is 1): three.js uploaded the levels where the runtime reads them."""
    from btfcl.glsl.host import pixel_uv, plane_reference
    from btfcl.glsl.lights import Light

    driver, url = page
    assert model in _ready(driver, url, "probe.html")
    decoder = load_model(exported["outputs"][model], 1)
    eye, lights = (0.3, -0.6, 1.4), [Light((-0.4, 0.2, 0.9), "directional", intensity=1.2)]
    pixels = driver.execute_script("return window.btfclProbeMesh(...arguments);", model,
                                   list(eye), [[list(li.vector), list(li.rgb)] for li in lights],
                                   1)
    got = np.array(pixels, np.float64).reshape(decoder.height, decoder.width, 4)[::-1, :, :3]
    uv = pixel_uv(decoder.width, decoder.height).reshape(-1, 2)
    expected = plane_reference(decoder, eye, lights, uv).reshape(got.shape)
    data_range = float(exported["data"].to_array().max())
    assert np.abs(got - expected).max() <= TOLERANCE * data_range
    level0 = plane_reference(load_model(exported["outputs"][model]), eye, lights, uv)
    assert np.abs(level0.reshape(got.shape) - expected).max() > 5 * TOLERANCE * data_range


def test_the_example_page_draws_the_materials_without_errors(page):
    driver, url = page
    driver.get(f"{url}/index.html?export=export/&still=1")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        state = driver.execute_script("return [document.body.dataset.ready || null,"
                                      " document.body.dataset.error || null];")
        if state != [None, None]:
            break
        time.sleep(0.2)
    assert state[0] == "true", state
    time.sleep(1.0)                                     # a few frames
    lit = driver.execute_script("""
        const canvas = document.querySelector('canvas');
        const probe = document.createElement('canvas');
        probe.width = canvas.width; probe.height = canvas.height;
        const context = probe.getContext('2d');
        context.drawImage(canvas, 0, 0);
        const data = context.getImageData(0, 0, probe.width, probe.height).data;
        let lit = 0;
        for (let i = 0; i < data.length; i += 4) {
            if (data[i] + data[i + 1] + data[i + 2] > 120) lit++;
        }
        return lit / (data.length / 4);""")
    assert lit > 0.02, lit                              # the three objects, not a blank frame
    errors = [entry for entry in driver.get_log("browser") if entry["level"] == "SEVERE"]
    assert not errors, errors
