"""``btfcl build``: the plan, the cache (hit, miss, invalidation), the exported materials
and the trimmed scene.glsl on every GLSL target and on a headless GPU context."""

import json
import shutil

import numpy as np
import pytest
from click.testing import CliRunner
from gl_support import check_compiles, context, render_tolerance

from btfcl.cli import main
from btfcl.core.atomic import OutputError
from btfcl.core.metrics import evaluate
from btfcl.glsl.source import TARGETS, fragment_source
from btfcl.io import save_btf
from btfcl.models import load_model
from btfcl.output.levels import level_count
from btfcl.output.model import read_manifest
from btfcl.scene import build as build_module
from btfcl.scene.build import SceneBuild
from btfcl.scene.manifest import SceneError, read_scene
from btfcl.scene.runtime import load_scene
from btfcl.synth.render import synthesize

SCENE = """\
[scene]
name = "test-room"
uses = ["tiles", "cloth", "chosen"]

[[materials]]
name = "tiles"
source = "tiles.npz"
model = "laf"
options = { lobes = 1 }
resolution = 4
lights = { fixed = [[30, 40]] }

[[materials]]
name = "cloth"
source = { synth = "leather", size = 6, seed = 2 }
model = "pca"
options = { components = 2 }
views = { cone = 30 }

[[materials]]
name = "chosen"
source = { synth = "metal", size = 6, seed = 3 }
model = "auto"
eps_target = 0.2
resolution = [3, 4]
lights = { fixed = [[30, 40], [60, 100]] }
colour = "luminance"

[[materials]]
name = "spare"
source = { synth = "fabric", size = 6 }
model = "pca"
"""


def write_scene(folder, text=SCENE):
    if not (folder / "tiles.npz").exists():
        save_btf(synthesize("stone", 8, seed=1), folder / "tiles.npz")
    (folder / "scene.toml").write_text(text)
    return read_scene(folder / "scene.toml")


def quiet_build(scene, output):
    return SceneBuild(scene, output, log=lambda line: None)


def fit_steps(summary):
    return {s["material"]: s["note"] for s in summary["steps"] if s["name"] == "fit"}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scene")
    scene = write_scene(folder)
    output = folder / "out"
    return folder, output, quiet_build(scene, output).run()


def test_the_first_build_fits_each_used_material_once(built):
    _, output, summary = built
    assert set(summary["materials"]) == {"tiles", "cloth", "chosen"}
    assert summary["unused"] == ["spare"]
    assert fit_steps(summary) == {"tiles": "", "cloth": "", "chosen": ""}
    assert not (output / "materials" / "spare").exists()
    tiles, cloth, chosen = (summary["materials"][n] for n in ("tiles", "cloth", "chosen"))
    assert tiles["views"] == [81, 81] and tiles["lights"][0] < 81
    assert cloth["views"][0] < 81 and cloth["lights"] == [81, 81]
    assert chosen["trials"] and chosen["reason"]
    manifest = read_manifest(output / chosen["path"])
    assert (manifest["height"], manifest["width"]) == (3, 4)
    # exported textures cover only the directions the scene reaches
    assert len(manifest["lights"]["theta_deg"]) == chosen["lights"][0]
    cloth_manifest = read_manifest(output / cloth["path"])
    assert len(cloth_manifest["views"]["theta_deg"]) == cloth["views"][0]
    # the library's lobe loops run to the scene's largest lobe count
    lobes = max(read_manifest(output / m["path"])["parameters"]["lobes"]
                for m in summary["materials"].values() if m["model"] in ("laf", "slaf", "rf"))
    assert summary["schema_version"] == 3 and summary["macros"]["BTF_MAX_LOBES"] == lobes
    assert f"#define BTF_MAX_LOBES {lobes}\n" in (output / "scene.glsl").read_text()


def test_reported_eps_is_on_the_data_the_scene_uses(built):
    """The build's eps equals an independent evaluation of the exported model against the
    source, filtered and restricted the same way (float32 sums: 1e-4 relative)."""
    folder, output, summary = built
    scene = read_scene(folder / "scene.toml")
    builder = quiet_build(scene, folder / "unused-output")
    for plan in builder.plans:
        entry = summary["materials"][plan.material.name]
        model = load_model(output / entry["path"])
        report = evaluate(model.btf(), builder.scene_data(plan), ciede2000=False)
        assert report.eps_avg == pytest.approx(entry["eps_avg"], rel=1e-4)
        if plan.material.colour == "luminance":
            data = builder.scene_data(plan).to_array()
            np.testing.assert_array_equal(data[..., 0], data[..., 2])


def test_a_rebuild_with_nothing_changed_fits_nothing(built, tmp_path):
    folder, output, summary = built
    again = quiet_build(read_scene(folder / "scene.toml"), output).run()
    assert set(fit_steps(again).values()) == {"cached"}
    assert not [s for s in again["steps"] if s["name"] in ("render", "export")]
    assert [s["note"] for s in again["steps"] if s["name"] == "trials"] == ["cached"]
    assert {n: m["key"] for n, m in again["materials"].items()} == \
        {n: m["key"] for n, m in summary["materials"].items()}


def test_editing_one_material_refits_only_that_one(built, tmp_path):
    folder, output, _ = built
    copy = tmp_path / "out"
    shutil.copytree(output, copy)
    scene = write_scene(folder, SCENE.replace("components = 2 }\nviews",
                                              "components = 3 }\nviews"))
    try:
        summary = quiet_build(scene, copy).run()
    finally:
        write_scene(folder)
    assert fit_steps(summary) == {"tiles": "cached", "cloth": "", "chosen": "cached"}
    assert summary["materials"]["cloth"]["parameters"]["components"] == 3
    # dropping a material from the scene removes its folder
    scene = write_scene(tmp_path, SCENE.replace('uses = ["tiles", "cloth", "chosen"]',
                                                'uses = ["tiles"]'))
    shutil.copy(folder / "tiles.npz", tmp_path / "tiles.npz")
    summary = quiet_build(scene, copy).run()
    assert set(summary["materials"]) == {"tiles"}
    assert not (copy / "materials" / "cloth").exists()


@pytest.mark.parametrize(("old", "new", "changed"), [
    ("resolution = 4", "resolution = 2", {"tiles"}),
    ("[[30, 40]]", "[[50, 40]]", {"tiles"}),
    ("views = { cone = 30 }", "views = { cone = 50 }", {"cloth"}),
    ('colour = "luminance"', 'colour = "rgb"', {"chosen"}),
    ("seed = 2", "seed = 5", {"cloth"}),
    ("lobes = 1", "lobes = 2", {"tiles"}),
])
def test_every_input_of_a_result_is_in_its_key(built, old, new, changed):
    folder, output, _ = built
    baseline = {p.material.name: p for p in quiet_build(read_scene(folder / "scene.toml"),
                                                        output).plans}
    try:
        plans = quiet_build(write_scene(folder, SCENE.replace(old, new)), output).plans
    finally:
        write_scene(folder)
    for plan in plans:
        name = plan.material.name
        key = plan.fit_key if plan.model else plan.trials_key
        old_key = baseline[name].fit_key if plan.model else baseline[name].trials_key
        assert (key != old_key) == (name in changed), name


def keys(scene, output):
    """Per material the key of its result: the fit, or for auto the trials."""
    return {p.material.name: p.fit_key if p.model else p.trials_key
            for p in quiet_build(scene, output).plans}


def test_changed_data_and_software_miss_the_cache(built, monkeypatch):
    folder, output, _ = built
    scene = read_scene(folder / "scene.toml")
    before = keys(scene, output)
    save_btf(synthesize("stone", 8, seed=7), folder / "tiles.npz")     # new bytes, same name
    try:
        after = keys(scene, output)
    finally:
        save_btf(synthesize("stone", 8, seed=1), folder / "tiles.npz")
    assert after["tiles"] != before["tiles"] and after["cloth"] == before["cloth"]
    monkeypatch.setattr(build_module, "software_digest", lambda: "another version")
    other = keys(scene, output)
    assert all(other[name] != before[name] for name in before)


def test_a_failed_build_leaves_the_previous_output(built, tmp_path, monkeypatch):
    folder, output, _ = built
    copy = tmp_path / "out"
    shutil.copytree(output, copy)
    before = (copy / "scene.json").read_text()
    scene = write_scene(folder, SCENE.replace("lobes = 1", "lobes = 2"))
    write_scene(folder)

    def broken(self, btf, model, options, quiet=False, mipmaps=False):
        raise RuntimeError("the device went away")

    monkeypatch.setattr(SceneBuild, "_fit", broken)
    with pytest.raises(RuntimeError, match="went away"):
        quiet_build(scene, copy).run()
    assert (copy / "scene.json").read_text() == before
    assert read_manifest(copy / "materials" / "tiles")["parameters"]["lobes"] == 1


@pytest.mark.parametrize(("old", "new", "message"), [
    ("resolution = 4", "resolution = 16", "resolution 16 x 16 exceeds the source's 8 x 8"),
    ("components = 2 }\nviews = { cone = 30 }", "components = 4 }\nlights = { fixed = "
     "[[10, 0]] }", "with the directions the scene keeps: 4 PCA components, but the data "
     "has 3 measured lights"),
])
def test_planning_errors_name_the_material(built, tmp_path, old, new, message):
    folder, _, _ = built
    shutil.copy(folder / "tiles.npz", tmp_path / "tiles.npz")
    scene = write_scene(tmp_path, SCENE.replace(old, new))
    with pytest.raises(SceneError, match=rf"scene\.toml:\d+: material '\w+': ({message})"):
        quiet_build(scene, tmp_path / "out")


def test_the_output_folder_must_be_a_scene_build(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="is not a btfcl scene build"):
        SceneBuild(write_scene(tmp_path), tmp_path, log=lambda line: None)
    assert (tmp_path / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize("target", list(TARGETS))
def test_scene_glsl_compiles_for_every_target(built, tmp_path, target):
    _, output, summary = built
    library = (output / "scene.glsl").read_text()
    assert "btf_lpca(" not in library or "lpca" in {m["model"] for m in
                                                  summary["materials"].values()}
    for entry in summary["materials"].values():
        manifest = read_manifest(output / entry["path"])
        check_compiles(fragment_source(manifest, target, library=library), target, tmp_path)


def test_the_built_scene_renders_like_the_decoder(built, rng):
    _, output, summary = built
    models = load_scene(context(), output)
    assert set(models) == set(summary["materials"])
    for name, runtime in models.items():
        decoder = load_model(output / summary["materials"][name]["path"])
        data_range = float(np.abs(decoder.btf().to_array()).max())
        for _ in range(3):
            view = rng.normal(size=3) * [0.3, 0.3, 0.1] + [0, 0, 1]
            light = rng.normal(size=3) * [0.3, 0.3, 0.1] + [0, 0, 1]
            view, light = view / np.linalg.norm(view), light / np.linalg.norm(light)
            expected = decoder.render(view, light)
            got = runtime.render(view, light)
            scale = max(data_range, float(np.abs(expected).max()))
            assert np.abs(got - expected).max() <= render_tolerance(runtime.manifest["model"],
                                                                    scale)
        runtime.release()


def test_the_command_line_prints_plan_steps_and_skips(built, tmp_path):
    folder, output, _ = built
    copy = tmp_path / "out"
    shutil.copytree(output, copy)
    result = CliRunner().invoke(main, ["build", str(folder / "scene.toml"), "-o", str(copy)])
    assert result.exit_code == 0, result.output
    assert "spare: not used by the scene, skipped" in result.output
    assert "fit reused from the cache" in result.output and "steps:" in result.output
    plan = CliRunner().invoke(main, ["build", str(folder / "scene.toml"), "-o", str(copy),
                                     "--plan-only"])
    assert plan.exit_code == 0 and "cached" in plan.output and "steps:" not in plan.output
    as_json = CliRunner().invoke(main, ["build", str(folder / "scene.toml"), "-o", str(copy),
                                        "--plan-only", "--json"])
    planned = json.loads(as_json.output)["materials"]
    assert planned["tiles"]["cached"] and planned["tiles"]["lights"][0] < 81
    bad = folder / "bad.toml"
    bad.write_text(SCENE.replace('model = "laf"', 'model = "lafx"'))
    failed = CliRunner().invoke(main, ["build", str(bad), "-o", str(tmp_path / "x")])
    assert failed.exit_code != 0 and "bad.toml:8: materials[0].model" in failed.output
    assert not (tmp_path / "x").exists()
    summary = json.loads((copy / "scene.json").read_text())
    assert summary["format"] == "btfcl-scene"


def test_outputs_are_copies_that_edits_cannot_spread_to_the_cache(tmp_path):
    scene = write_scene(tmp_path, SCENE.replace('uses = ["tiles", "cloth", "chosen"]',
                                                'uses = ["cloth"]'))
    output = tmp_path / "out"
    entry = quiet_build(scene, output).run()["materials"]["cloth"]
    material, cached = output / entry["path"], output / ".cache" / "fits" / entry["key"]
    names = sorted(p.name for p in cached.iterdir())
    assert sorted(p.name for p in material.iterdir()) == names
    assert not any((material / n).samefile(cached / n) for n in names)
    before = {n: (cached / n).read_bytes() for n in names}
    texture = material / next(n for n in names if n.endswith(".exr"))
    with open(texture, "r+b") as stream:              # an edit in place, as tools do
        stream.write(b"\0" * 64)
    assert {n: (cached / n).read_bytes() for n in names} == before
    shutil.rmtree(material)
    again = quiet_build(scene, output).run()
    assert fit_steps(again) == {"cloth": "cached"}
    assert {n: (material / n).read_bytes() for n in names} == before
    load_model(material)


def test_a_scene_build_exports_for_the_web(built, tmp_path):
    _, output, summary = built
    result = CliRunner().invoke(main, ["web", str(output), "-o", str(tmp_path / "web")])
    assert result.exit_code == 0, result.output
    index = json.loads((tmp_path / "web" / "materials.json").read_text())
    assert {m["name"] for m in index["materials"]} == set(summary["materials"])
    for material in index["materials"]:
        manifest = read_manifest(output / summary["materials"][material["name"]]["path"])
        assert material["model"] == manifest["model"]
        assert material["uniforms"]["btf_size"] == [manifest["width"], manifest["height"]]
        for sampler in material["samplers"]:
            # the build leaves out direction textures a runtime never samples: so does this
            assert sampler["uniform"].removeprefix("btf_") in manifest["textures"]
            assert all((tmp_path / "web" / a["file"]).is_file() for a in sampler["arrays"])


def test_a_build_with_mipmaps_fits_the_levels_under_their_own_key(built, tmp_path):
    folder, output, summary = built
    scene = write_scene(folder)
    copy = tmp_path / "out"
    shutil.copytree(output, copy)
    levelled = SceneBuild(scene, copy, log=lambda line: None, mipmaps=True).run()
    # 4 x 4 texels: 2 levels, 6 x 6: 1, 3 x 4: none, the same fit as without, cached
    assert fit_steps(levelled) == {"tiles": "", "cloth": "", "chosen": "cached"}
    for name, material in levelled["materials"].items():
        manifest = read_manifest(copy / material["path"])
        levels = level_count(int(manifest["height"]), int(manifest["width"]))
        assert manifest.get("mip_levels", 0) == levels
        assert (material["key"] != summary["materials"][name]["key"]) == (levels > 0)
        assert (material["mip_level_bytes"] > 0) == (levels > 0)


def test_lobe_materials_a_scene_restricts_keep_their_source_elevation(tmp_path):
    """A view cone and fixed lights restrict the directions a material's fit sees, not those
    its source measured: both lobe materials of one source take one scene library."""
    from btfcl.models.lobes import measured_theta

    text = SCENE.replace('uses = ["tiles", "cloth", "chosen"]', 'uses = ["tiles", "front"]')
    text += """
[[materials]]
name = "front"
source = { synth = "fabric", size = 6, seed = 4 }
model = "laf"
options = { lobes = 1 }
resolution = 4
views = { cone = 30 }
lights = { fixed = [[20, 90]] }
"""
    summary = quiet_build(write_scene(tmp_path, text), tmp_path / "out").run()
    front = read_manifest(tmp_path / "out" / summary["materials"]["front"]["path"])
    assert max(front["views"]["theta_deg"]) < 75 and max(front["lights"]["theta_deg"]) < 75
    assert measured_theta(front) == 75
    assert summary["macros"]["BTF_MEASURED_THETA"] == 75
    assert "#define BTF_MEASURED_THETA 75\n" in (tmp_path / "out" / "scene.glsl").read_text()
