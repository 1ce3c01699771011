"""The scene manifest: a TOML file listing materials, how each is modelled, at what
resolution it is used and from which view and light directions it is seen (docs/scenes.md).

:func:`read_scene` parses and validates it; every error names the file, the line and the key.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

from btfcl.core.errors import BtfclError
from btfcl.models import get_spec, specs
from btfcl.synth.materials import material_names

try:
    import tomllib
except ModuleNotFoundError:          # Python 3.10
    import tomli as tomllib

COLOURS = ("rgb", "luminance")
MATERIAL_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


class SceneError(BtfclError):
    """A scene manifest that cannot be parsed or does not validate."""


@dataclass(frozen=True)
class Synthetic:
    """A built-in synthetic material rendered by btfcl (``btfcl synth``)."""

    name: str
    size: int
    seed: int = 0
    directions: str = "ubo2003"


@dataclass(frozen=True)
class Directions:
    """Directions the scene produces, in the material's local frame (degrees).

    ``kind`` is ``"all"``, ``"cone"`` (within ``cone_deg`` of the direction ``axis``, given
    as (theta, phi)) or ``"fixed"`` (the directions ``fixed``, as (theta, phi) pairs).
    """

    kind: str = "all"
    cone_deg: float = 90.0
    axis: tuple[float, float] = (0.0, 0.0)
    fixed: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class Material:
    """One material of the scene, as the manifest states it."""

    name: str
    source: Path | Synthetic
    model: str                                     # a registered model's name, or "auto"
    options: dict = field(default_factory=dict)    # fixed model: `btfcl fit` options
    resolution: tuple[int, int] | None = None      # (height, width) used; None: the source's
    colour: str = "rgb"
    views: Directions = Directions()
    lights: Directions = Directions()
    eps_target: float | None = None                # auto: average eps to reach
    budget_mib: float | None = None                # auto: most texture memory
    line: int = 0                                  # of its [[materials]] header


@dataclass(frozen=True)
class Scene:
    """A validated scene manifest."""

    path: Path
    name: str
    materials: tuple[Material, ...]                # only those the scene uses
    unused: tuple[str, ...]                        # listed but not used: never fitted
    budget_mib: float | None = None                # auto materials together


class Locator:
    """Finds the line of a key in a TOML manifest's text, within the ``N``-th entry of its
    array of tables ``table`` (``[[materials]]``, ``[[jobs]]``), for error messages."""

    def __init__(self, path: Path, text: str, table: str = "materials"):
        self.path, self.table = path, table
        self.lines = text.splitlines()
        self.headers = [i + 1 for i, line in enumerate(self.lines)
                        if line.strip().startswith(f"[[{table}]]")]

    def line(self, key: str, material: int | None = None) -> int:
        first, last = 1, len(self.lines)
        if material is not None and material < len(self.headers):
            first = self.headers[material]
            following = self.headers[material + 1:]
            last = following[0] - 1 if following else last
        for number in range(first, last + 1):
            if re.match(rf"\s*{re.escape(key)}\s*=", self.lines[number - 1]):
                return number
        return first

    def check_entry(self, entry, index: int, allowed: set[str], required: tuple[str, ...],
                    what: str) -> None:
        """SceneError unless the ``index``-th entry is a table of ``allowed`` keys holding
        the ``required`` ones (``what`` names such an entry)."""
        if not isinstance(entry, dict):
            raise self.error("expected a table", self.table)
        unknown = sorted(set(entry) - allowed)
        if unknown:
            raise self.error(f"unknown key; {what} takes {', '.join(sorted(allowed))}",
                             unknown[0], index)
        for key in required:
            if key not in entry:
                raise self.error("missing", key, index)

    def error(self, message: str, key: str, material: int | None = None) -> SceneError:
        where = f"{self.table}[{material}].{key}" if material is not None else key
        return SceneError(f"{self.path}:{self.line(key, material)}: {where}: {message}")


def _positive(value, what: str, integer: bool = False) -> float:
    kinds = (int,) if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kinds) or not math.isfinite(value) \
            or value <= 0:
        raise ValueError(f"expected a positive {'integer' if integer else 'number'} for "
                         f"{what}, got {value!r}")
    return value


def _angles(value, what: str) -> tuple[float, float]:
    if (not isinstance(value, list) or len(value) != 2
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)):
        raise ValueError(f"{what}: expected [theta, phi] in degrees, got {value!r}")
    theta, phi = float(value[0]), float(value[1])
    if not (math.isfinite(theta) and math.isfinite(phi)):
        raise ValueError(f"{what}: [{theta:g}, {phi:g}] is not finite")
    if not 0.0 <= theta < 90.0:
        raise ValueError(f"{what}: theta {theta:g} degrees is outside the upper hemisphere "
                         "[0, 90)")
    return theta, phi


def _directions(value) -> Directions:
    if value == "all":
        return Directions()
    if not isinstance(value, dict):
        raise ValueError(f"expected \"all\", {{ cone = DEGREES }} or {{ fixed = [[theta, phi], "
                         f"...] }}, got {value!r}")
    unknown = set(value) - {"cone", "axis", "fixed"}
    if unknown:
        raise ValueError(f"unknown key {sorted(unknown)[0]!r}; use cone (with axis) or fixed")
    if "fixed" in value:
        if set(value) != {"fixed"}:
            raise ValueError("fixed directions take no cone or axis")
        fixed = value["fixed"]
        if not isinstance(fixed, list) or not fixed:
            raise ValueError("fixed: expected a non-empty list of [theta, phi] pairs")
        return Directions("fixed", fixed=tuple(_angles(d, f"fixed[{i}]")
                                               for i, d in enumerate(fixed)))
    if "cone" not in value:
        raise ValueError("an axis needs a cone angle: { cone = DEGREES, axis = [theta, phi] }")
    cone = float(_positive(value["cone"], "cone"))
    if cone > 180.0:
        raise ValueError(f"cone {cone:g} degrees is more than 180")
    axis = _angles(value.get("axis", [0.0, 0.0]), "axis")
    return Directions("cone", cone_deg=cone, axis=axis)


def _source(value, base: Path) -> Path | Synthetic:
    if isinstance(value, str):
        path = (base / value).resolve()
        if not path.exists():
            raise ValueError(f"{path} does not exist")
        return path
    if not isinstance(value, dict) or "synth" not in value:
        raise ValueError(f"expected a path or {{ synth = NAME, size = N }}, got {value!r}")
    unknown = set(value) - {"synth", "size", "seed", "directions"}
    if unknown:
        raise ValueError(f"unknown key {sorted(unknown)[0]!r} of a synthetic source")
    if value["synth"] not in material_names():
        raise ValueError(f"unknown synthetic material {value['synth']!r}; choose "
                         f"{', '.join(material_names())}")
    if value.get("directions", "ubo2003") not in ("ubo2003", "ubo2014"):
        raise ValueError(f"unknown direction set {value['directions']!r}; choose ubo2003 "
                         "or ubo2014")
    seed = value.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed!r}")
    return Synthetic(value["synth"], int(_positive(value.get("size"), "size", integer=True)),
                     seed, value.get("directions", "ubo2003"))


def _resolution(value) -> tuple[int, int]:
    if isinstance(value, list):
        if len(value) != 2:
            raise ValueError(f"expected N or [height, width], got {value!r}")
        return (int(_positive(value[0], "height", integer=True)),
                int(_positive(value[1], "width", integer=True)))
    size = int(_positive(value, "resolution (N or [height, width])", integer=True))
    return size, size


def _options(value, model: str) -> dict:
    if not isinstance(value, dict):
        raise ValueError(f"expected a table of model options, got {value!r}")
    if model == "auto":
        if value:
            raise ValueError("model \"auto\" chooses its own options; give eps_target or "
                             "budget_mib instead")
        return {}
    spec = get_spec(model)
    try:
        spec.check_options(value)
    except BtfclError as error:
        raise ValueError(str(error)) from None
    return dict(value)


MATERIAL_KEYS = {"name", "source", "model", "options", "resolution", "colour", "views",
                 "lights", "eps_target", "budget_mib"}


def _material(entry, index: int, base: Path, where: Locator) -> Material:
    where.check_entry(entry, index, MATERIAL_KEYS, ("name", "source", "model"), "a material")
    values = {"line": where.headers[index] if index < len(where.headers) else 0}
    parsers = {
        "name": _name,
        "source": lambda v: _source(v, base),
        "model": lambda v: _choice(v, (*specs(), "auto")),
        "resolution": _resolution,
        "colour": lambda v: _choice(v, COLOURS),
        "views": _directions,
        "lights": _directions,
        "eps_target": lambda v: float(_positive(v, "eps_target")),
        "budget_mib": lambda v: float(_positive(v, "budget_mib")),
    }
    for key, parse in parsers.items():
        if key in entry:
            try:
                values[key] = parse(entry[key])
            except ValueError as error:
                raise where.error(str(error), key, index) from None
    try:
        values["options"] = _options(entry.get("options", {}), values["model"])
    except ValueError as error:
        raise where.error(str(error), "options", index) from None
    if values["model"] != "auto":
        for key in ("eps_target", "budget_mib"):
            if key in values:
                raise where.error(f"applies to model \"auto\", not {values['model']!r}", key,
                                  index)
    return Material(**values)


def _name(value) -> str:
    if not isinstance(value, str) or not MATERIAL_NAME.match(value):
        raise ValueError(f"expected 1 to 64 letters, digits, '_' or '-', got {value!r}")
    return value


def _file_name(path: Path) -> str:
    """The scene's name from its file name, made valid."""
    return re.sub(r"[^A-Za-z0-9_-]", "-", path.stem)[:64] or "scene"


def _choice(value, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"{value!r} is not one of {', '.join(choices)}")
    return value


def read_toml(path: Path) -> tuple[str, dict]:
    """The text and the data of a TOML manifest; SceneError naming the file, and for a
    syntax error its line and column."""
    try:
        text = path.read_text()
    except OSError as error:
        raise SceneError(f"{path}: {error.strerror or error}") from None
    except UnicodeDecodeError:
        raise SceneError(f"{path}: not a UTF-8 text file") from None
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        at = re.search(r"\(at line (\d+), column (\d+)\)", str(error))
        where = f"{path}:{at.group(1)}:{at.group(2)}" if at else str(path)
        message = re.sub(r"\s*\(at line \d+, column \d+\)", "", str(error))
        raise SceneError(f"{where}: TOML syntax: {message}") from None


def read_scene(path: str | Path) -> Scene:
    """Parse and validate a scene manifest; SceneError with the line and key otherwise."""
    path = Path(path)
    text, data = read_toml(path)
    where = Locator(path, text)
    unknown = sorted(set(data) - {"scene", "materials"})
    if unknown:
        raise where.error("unknown table; a scene has [scene] and [[materials]]", unknown[0])
    header = data.get("scene", {})
    if not isinstance(header, dict):
        raise where.error("expected a table", "scene")
    unknown = sorted(set(header) - {"name", "uses", "eps_target", "budget_mib"})
    if unknown:
        raise where.error("unknown key of [scene]; it takes name, uses, eps_target, "
                          "budget_mib", unknown[0])
    entries = data.get("materials")
    if not isinstance(entries, list) or not entries:
        raise SceneError(f"{path}: the scene lists no [[materials]]")
    defaults = {}
    try:
        name = _name(header["name"]) if "name" in header else _file_name(path)
    except ValueError as error:
        raise where.error(str(error), "name") from None
    for key in ("eps_target", "budget_mib"):
        if key in header:
            try:
                defaults[key] = float(_positive(header[key], key))
            except ValueError as error:
                raise where.error(str(error), key) from None
    materials = [_material(entry, i, path.parent, where) for i, entry in enumerate(entries)]
    names = [m.name for m in materials]
    for i, material in enumerate(materials):
        if material.name in names[:i]:
            raise where.error(f"{material.name!r} is listed twice", "name", i)
    uses = header.get("uses", names)
    if not isinstance(uses, list) or not all(isinstance(u, str) for u in uses) or not uses:
        raise where.error("expected a non-empty list of material names", "uses")
    for used in uses:
        if used not in names:
            raise where.error(f"{used!r} is not a listed material ({', '.join(names)})", "uses")
    materials = [_with_defaults(m, defaults) for m in materials]
    for i, material in enumerate(materials):
        if (material.model == "auto" and material.name in uses and material.eps_target is None
                and material.budget_mib is None and "budget_mib" not in defaults):
            raise where.error("model \"auto\" needs an eps_target or a budget_mib (here or in "
                              "[scene])", "model", i)
    return Scene(path, name, tuple(m for m in materials if m.name in uses),
                 tuple(n for n in names if n not in uses), defaults.get("budget_mib"))


def _with_defaults(material: Material, defaults: dict) -> Material:
    if material.model != "auto" or material.eps_target is not None:
        return material
    return replace(material, eps_target=defaults.get("eps_target"))
