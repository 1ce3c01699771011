"""A model defined outside btfcl, registered through its spec, reaches every part that lists
models: the command line (fit with its own option, info, eval), the scene manifest, ``auto``
and the GLSL host (sources that compile, a render equal to its decoder). The toy model: per
texel one RGB colour, the mean of the texel's samples plus a ``bias``; a direction-free GLSL
function reads it back."""

import json
import re

import numpy as np
import pytest
from click.testing import CliRunner
from gl_support import check_compiles, context, shader_tools

from btfcl.cli import main
from btfcl.core.btf import Tile
from btfcl.core.metrics import error_sums
from btfcl.core.precision import DTYPES, KINDS, as_stored
from btfcl.glsl.shader_cost import shader_cost
from btfcl.glsl.source import TARGETS, fragment_source
from btfcl.io import save_btf
from btfcl.models import fit_model, load_model, registry
from btfcl.models.decoder import FittedModel
from btfcl.models.fitter import ModelFitter, TilePart, TileWork
from btfcl.models.spec import SIZE, GlslSide, ModelSpec, Option, Texture
from btfcl.output.model import TextureSet, read_manifest, write_model
from btfcl.output.textures import SlotLayout
from btfcl.scene import auto
from btfcl.scene.build import SceneBuild
from btfcl.scene.manifest import SceneError, read_scene
from btfcl.synth.render import synthesize

SNIPPET = """// btfcl test model: one colour per texel, whatever the directions.
#ifndef BTF_TOY_GLSL
#define BTF_TOY_GLSL

// The texel's colour; 0 for light.z <= 0, as every model.
vec3 btf_toy(sampler2DArray colour, ivec2 size, vec2 uv, vec3 view, vec3 light) {
    if (light.z <= 0.0) return vec3(0.0);
    return btf_slot_fetch(colour, size, 0, btf_texel(uv, size), 0).rgb;
}

#endif  // BTF_TOY_GLSL
"""


class ToyWork(TileWork):
    """A tile's colours: per texel the mean over (view, light) of the data, plus ``bias``."""

    def __init__(self, bias: float):
        self.bias = bias

    def __call__(self, tile: Tile, device, timer) -> TilePart:
        mean = tile.data.mean(axis=(0, 1), dtype=np.float64) + self.bias
        return TilePart({kind: error_sums(as_stored(mean, kind)[None, None] - tile.data, (0, 1))
                         for kind in KINDS}, mean)


class ToyFitter(ModelFitter):
    """The toy model for the fit driver: its work per tile, and one colour slot."""

    def __init__(self, run, options):
        super().__init__(run, options)
        self.layout = SlotLayout.plan(1, run.btf.height, run.btf.width, 3)
        self.colour = self.layout.allocate("float")

    def tile_work(self) -> ToyWork:
        return ToyWork(self.options["bias"])

    def keep(self, rows, cols, mean) -> None:
        self.layout.put(self.colour, 0, rows, cols, mean)

    def largest(self) -> float:
        return float(np.abs(self.colour[0]).max())

    def textures(self, precision: str) -> dict[str, TextureSet]:
        return {"colour": TextureSet(self.layout, precision,
                                     [a.astype(DTYPES[precision]) for a in self.colour],
                                     "slot 0: the texel's colour")}


class ToyModel(FittedModel):
    name = "toy"

    def decode(self, rows, cols, views, lights, out=None):
        texture = self.textures["colour"]
        colour = texture.layout.get(texture.arrays, 0, rows, cols).astype(np.float64)
        out = np.empty((len(views), *colour.shape)) if out is None else out
        out[...] = colour
        return out


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    snippet = tmp_path_factory.mktemp("toy") / "btf_toy.glsl"
    snippet.write_text(SNIPPET)
    spec = ModelSpec(
        name="toy", title="mean colour", fitter=ToyFitter, decoder=ToyModel,
        options=(Option("bias", float, 0.0, "added to every colour", low=0.0, high=1.0),),
        storage=lambda parameters, shape: {"paper_values_per_texel": 3,
                                           "paper_bytes_per_texel": 3},
        label=lambda options: f"toy {options['bias']:g}",
        glsl=GlslSide(function="btf_toy", snippets=("btf_texture.glsl", snippet),
                      textures=(Texture("colour"),), directions=(), scalars=(SIZE,)),
        trials=({"bias": 0.0},), trial_texels=64)
    registry.register(spec)
    yield spec
    registry.unregister("toy")


@pytest.fixture(scope="module")
def material(tmp_path_factory):
    folder = tmp_path_factory.mktemp("toy-data")
    save_btf(synthesize("stone", 6, seed=4), folder / "stone.npz")
    return folder / "stone.npz"


def invoke(*args):
    result = CliRunner().invoke(main, ["-q", *map(str, args)])
    return result.exit_code, result.output


def test_the_command_line_fits_and_evaluates_it(toy, material, tmp_path):
    code, text = invoke("fit", "--help")
    assert code == 0 and "--bias" in text and "toy: added to every colour" in text
    code, text = invoke("fit", material, "--model", "toy", "--bias", "0.25", "-o",
                        tmp_path / "out", "--json")
    assert code == 0, text
    summary = json.loads(text)
    assert summary["model"] == "toy" and summary["parameters"] == {"bias": 0.25}
    manifest = read_manifest(tmp_path / "out")
    assert manifest["storage"]["paper_values_per_texel"] == 3
    code, text = invoke("eval", tmp_path / "out", material, "--json", "--no-ciede2000")
    assert code == 0, text
    assert json.loads(text)["eps_avg"] == pytest.approx(manifest["fit"]["eps_avg"], rel=1e-5)
    code, text = invoke("info", tmp_path / "out", "--no-stats")
    assert code == 0 and "toy (bias=0.25)" in text
    code, text = invoke("fit", material, "--model", "laf", "--bias", "0.1", "-o", tmp_path / "x")
    assert code == 2 and "--bias applies to --model toy" in text
    code, text = invoke("fit", material, "--model", "toy", "--bias", "2", "-o", tmp_path / "x")
    assert code != 0 and "2" in text and not (tmp_path / "x").exists()


def test_the_fit_is_what_its_decoder_reads(toy, material, tmp_path):
    from btfcl.io import open_btf

    btf = open_btf(material)
    write_model(fit_model("toy", btf, bias=0.125, precision="float"), tmp_path / "toy")
    model = load_model(tmp_path / "toy")
    expected = btf.to_array().astype(np.float64).mean(axis=(0, 1)) + 0.125
    np.testing.assert_allclose(model.measured(slice(0, 6), slice(0, 6))[7, 3], expected,
                               rtol=1e-6)


SCENE = """\
[[materials]]
name = "fixed"
source = "{source}"
model = "toy"
options = {{ bias = {bias} }}

[[materials]]
name = "picked"
source = {{ synth = "fabric", size = 4 }}
model = "auto"
budget_mib = {budget}
"""


def test_scene_manifests_and_auto_take_it(toy, material, tmp_path):
    assert any(c.model == "toy" for c in auto.candidates())
    path = tmp_path / "scene.toml"
    path.write_text(SCENE.format(source=material, bias=2, budget=1))
    with pytest.raises(SceneError, match=r"scene\.toml:5: materials\[0\]\.options: bias: "
                                         r"expected a number from 0 to 1, got 2"):
        read_scene(path)
    # a budget only the toy model's single colour texture fits (LAF needs 6 slots a texel)
    path.write_text(SCENE.format(source=material, bias=0.5, budget=0.0001))
    summary = SceneBuild(read_scene(path), tmp_path / "out", log=lambda line: None).run()
    assert summary["materials"]["fixed"]["parameters"] == {"bias": 0.5}
    assert summary["materials"]["picked"]["model"] == "toy"
    assert summary["materials"]["fixed"]["function"] == "btf_toy"
    library = (tmp_path / "out" / "scene.glsl").read_text()
    assert re.search(r"^vec3 btf_toy\(", library, re.MULTILINE)
    assert "btf_direction_weights" not in library     # the toy looks up no directions


def test_the_glsl_host_compiles_and_renders_it(toy, material, tmp_path):
    from btfcl.glsl.host import RuntimeModel
    from btfcl.io import open_btf

    write_model(fit_model("toy", open_btf(material), precision="float"), tmp_path / "toy")
    manifest = read_manifest(tmp_path / "toy")
    for target in TARGETS:
        check_compiles(fragment_source(manifest, target), target, tmp_path)
    shader_tools()
    cost = shader_cost(manifest)                 # one colour fetch a fragment, light or not
    assert cost.tex(1) == 1 and cost.tex(2) <= 2 and cost.alu(1) > 0
    runtime = RuntimeModel(context(), tmp_path / "toy")
    view, light = np.array([0.3, -0.2, 0.93]), np.array([-0.5, 0.1, 0.86])
    got = runtime.render(view / np.linalg.norm(view), light / np.linalg.norm(light))
    expected = load_model(tmp_path / "toy").render(view, light)
    runtime.release()
    np.testing.assert_allclose(got, expected, atol=1e-6)
