"""Scene manifests: what validates, and errors that name the line and key of what does not."""

import re
from pathlib import Path

import pytest

from btfcl.scene.manifest import Synthetic, read_scene

GOOD = """\
[scene]
name = "room"
uses = ["floor", "wall"]
eps_target = 0.1

[[materials]]
name = "floor"
source = { synth = "stone", size = 16, seed = 2 }
model = "auto"
resolution = 8
views = { cone = 40 }
lights = { fixed = [[30, 45], [60, 200]] }

[[materials]]
name = "wall"
source = "wall.npz"
model = "pca"
options = { components = 4 }
resolution = [4, 8]
colour = "luminance"

[[materials]]
name = "spare"
source = { synth = "metal", size = 8 }
model = "laf"
"""


def write(folder: Path, text: str) -> Path:
    (folder / "wall.npz").write_bytes(b"")
    path = folder / "scene.toml"
    path.write_text(text)
    return path


def test_a_valid_manifest_reads_into_materials(tmp_path):
    scene = read_scene(write(tmp_path, GOOD))
    assert scene.name == "room"
    assert [m.name for m in scene.materials] == ["floor", "wall"]
    assert scene.unused == ("spare",)
    floor, wall = scene.materials
    assert floor.source == Synthetic("stone", 16, 2, "ubo2003")
    assert floor.eps_target == 0.1                      # the scene's default
    assert floor.views.kind == "cone" and floor.views.cone_deg == 40
    assert floor.lights.fixed == ((30.0, 45.0), (60.0, 200.0))
    assert floor.resolution == (8, 8) and floor.line == 6
    assert wall.source == (tmp_path / "wall.npz").resolve()
    assert wall.options == {"components": 4} and wall.resolution == (4, 8)
    assert wall.colour == "luminance" and wall.lights.kind == "all"


@pytest.mark.parametrize(("old", "new", "message", "key"), [
    ('model = "pca"', 'model = "svd"', r"materials\[1\]\.model: 'svd' is not one of",
     'model = "svd"'),
    ("options = { components = 4 }", "options = { lobes = 2 }",
     r"materials\[1\]\.options: 'lobes' is not an option of pca", "options = { lobes"),
    ("resolution = 8", "resolution = 0", r"materials\[0\]\.resolution: expected a positive",
     "resolution = 0"),
    ("views = { cone = 40 }", "views = { cone = 40, tilt = 3 }",
     r"materials\[0\]\.views: unknown key 'tilt'", "views ="),
    ("[[30, 45], [60, 200]]", "[[30, 45], [95, 200]]",
     r"materials\[0\]\.lights: fixed\[1\]: theta 95 degrees is outside the upper hemisphere",
     "lights ="),
    ('colour = "luminance"', 'colour = "grey"', r"materials\[1\]\.colour: 'grey' is not one",
     "colour"),
    ('source = "wall.npz"', 'source = "missing.npz"', r"materials\[1\]\.source: .*missing.npz "
     "does not exist", "source = \"missing"),
    ('synth = "stone"', 'synth = "marble"', r"unknown synthetic material 'marble'", "synth"),
    ('uses = ["floor", "wall"]', 'uses = ["floor", "roof"]',
     r"uses: 'roof' is not a listed material", "uses"),
    ('name = "spare"', 'name = "floor"', r"materials\[2\]\.name: 'floor' is listed twice",
     'name = "floor"\nsource = { synth = "metal"'),
    ('model = "laf"', 'model = "laf"\nshiny = true', r"materials\[2\]\.shiny: unknown key",
     "shiny"),
    ('model = "auto"', 'model = "auto"\noptions = { components = 2 }',
     r"materials\[0\]\.options: model \"auto\" chooses its own options", "options = { comp"),
    ("eps_target = 0.1", "", r"materials\[0\]\.model: model \"auto\" needs an eps_target",
     'model = "auto"'),
    ('model = "pca"', 'model = "pca"\neps_target = 0.2',
     r"materials\[1\]\.eps_target: applies to model \"auto\"", "eps_target = 0.2"),
    ('model = "laf"', 'model = "laf"\noptions = { lobes = 9 }',
     r"materials\[2\]\.options: lobes: expected an integer from 1 to 4, got 9",
     "options = { lobes = 9"),
    ("eps_target = 0.1", "eps_target = -1", r"eps_target: expected a positive number",
     "eps_target = -1"),
    ('name = "room"', 'name = "a room"', r"name: expected 1 to 64 letters", 'name = "a room"'),
    ("[[30, 45], [60, 200]]", "[[30, nan], [60, 200]]", r"fixed\[0\]: \[30, nan\] is not finite",
     "lights ="),
])
def test_errors_name_the_line_and_key(tmp_path, old, new, message, key):
    assert old in GOOD
    text = GOOD.replace(old, new, 1)
    with pytest.raises(Exception, match=message) as raised:
        read_scene(write(tmp_path, text))
    expected_line = _line(text, key)
    assert re.search(rf"scene\.toml:{expected_line}: ", str(raised.value)), str(raised.value)


def _line(text: str, key: str) -> int:
    """The line where ``key`` (a fragment, possibly spanning lines) starts."""
    at = text.index(key)
    return text.count("\n", 0, at) + 1


def test_the_scene_name_defaults_to_the_file_name(tmp_path):
    path = write(tmp_path, GOOD.replace('name = "room"\n', ""))
    named = path.rename(tmp_path / "my scene.v2.toml")
    assert read_scene(named).name == "my-scene-v2"


def test_syntax_errors_and_empty_scenes_are_refused(tmp_path):
    with pytest.raises(Exception, match=r"scene\.toml:2:\d+: TOML syntax: Invalid value"):
        read_scene(write(tmp_path, "[scene]\nname = \n"))
    with pytest.raises(Exception, match="lists no \\[\\[materials\\]\\]"):
        read_scene(write(tmp_path, "[scene]\nname = \"x\"\n"))
    with pytest.raises(Exception, match="unknown table"):
        read_scene(write(tmp_path, GOOD + "\n[lamps]\nx = 1\n"))
    with pytest.raises(Exception, match="not a UTF-8"):
        path = tmp_path / "binary.toml"
        path.write_bytes(b"\xff\xfe\x00")
        read_scene(path)
