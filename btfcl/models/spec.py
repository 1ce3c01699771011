"""What btfcl knows about a model, in one record: a :class:`ModelSpec` per model, defined
beside the model and collected by :mod:`btfcl.models.registry`.

The command line, the scene manifest, ``auto``, the fit driver, the GLSL host, the shader-cost
counter and the benchmarks read a model's options, defaults, ranges, storage rule and GLSL
side from its spec, so a new model is one module (its spec, fitter and decoder) plus its
kernel and its GLSL snippet.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from btfcl.core.errors import BtfclError
from btfcl.core.resources import glsl_dir

if TYPE_CHECKING:
    from btfcl.models.decoder import FittedModel
    from btfcl.models.fitter import ModelFitter


class OptionError(BtfclError):
    """A model option that the model does not take, of the wrong type or out of range."""


@dataclass(frozen=True)
class Option:
    """One option of a model (``btfcl fit --NAME``, a scene material's ``options``): an
    integer or a float, its default, the closed range [low, high] it accepts, and what it
    means for this model."""

    name: str
    kind: type
    default: int | float
    help: str
    low: float = 0
    high: float = math.inf

    @property
    def flag(self) -> str:
        """The command-line flag, e.g. ``--training-texels``."""
        return "--" + self.name.replace("_", "-")

    def describe_range(self) -> str:
        kind = "an integer" if self.kind is int else "a number"
        if self.high < math.inf:
            return f"{kind} from {self.low:g} to {self.high:g}"
        return f"{'an integer' if self.kind is int else 'a finite number'} >= {self.low:g}"

    def check(self, value) -> int | float:
        """``value`` converted to the option's kind; OptionError naming the option when it is
        not of that kind or outside the range."""
        kinds = (int,) if self.kind is int else (int, float)
        if (isinstance(value, bool) or not isinstance(value, kinds)
                or not math.isfinite(value) or not self.low <= value <= self.high):
            raise OptionError(f"{self.name}: expected {self.describe_range()}, got {value!r}")
        return self.kind(value)


@dataclass(frozen=True)
class Texture:
    """A texture the model's GLSL function takes, as a sampler of ``glsl_type``. With
    ``arrays_macro`` the texture may span several texture arrays and is passed as a sampler
    array whose length that macro defines (the manifest's count of its arrays)."""

    name: str
    glsl_type: str = "sampler2DArray"
    arrays_macro: str = ""


@dataclass(frozen=True)
class Scalar:
    """A size argument of the model's GLSL function: its name (the host's uniform is
    ``btf_<name>``), GLSL type and its value read from an output's manifest. With
    ``bound_macro`` the snippets' loops over it run to that macro (a constant, so that a
    SIMD renderer need not run a loop of unknown length), which a host defines as the
    largest value among its materials; the snippet's default is the largest allowed."""

    name: str
    glsl_type: str
    value: Callable[[dict], int | tuple[int, int]]
    bound_macro: str = ""


@dataclass(frozen=True)
class Macro:
    """A configuration macro of the model's snippets, not an argument: its name, its value
    for one output (read from the manifest) and the snippets' ``default`` where a shader
    does not define it. Every material a shader evaluates must have the shader's value."""

    name: str
    value: Callable[[dict], int]
    default: int


MAX_TAPS = 16      # the most taps a level filter takes along a footprint

SIZE = Scalar("size", "ivec2", lambda m: (int(m["width"]), int(m["height"])))
VIEWS = Scalar("views", "int", lambda m: len(m["views"]["theta_deg"]))
LIGHTS = Scalar("lights", "int", lambda m: len(m["lights"]["theta_deg"]))


def parameter(name: str, parameter_name: str, bound_macro: str = "") -> Scalar:
    """An int argument taken from the manifest's ``parameters[parameter_name]``."""
    return Scalar(name, "int", lambda m: int(m["parameters"][parameter_name]), bound_macro)


@dataclass(frozen=True)
class GlslSide:
    """How the GLSL runtime evaluates the model: ``function`` in the ``snippets`` (file names
    in ``runtime_glsl/``, or paths, in include order) takes the model's ``textures``, then
    the lookup and triangle textures of each direction set in ``directions`` ("views",
    "lights"), then the ``scalars``, then ``uv, view, light``; the snippets read the
    ``macros`` too. The level filters (btfcl.glsl.source.mesh_fragment_source) take up to
    ``taps`` taps along a pixel's footprint by default, as many as it needs, or with
    ``constant_taps`` all of them on every footprint, in a loop of constant length."""

    function: str
    snippets: tuple[str | Path, ...]
    textures: tuple[Texture, ...]
    directions: tuple[str, ...]
    scalars: tuple[Scalar, ...]
    macros: tuple[Macro, ...] = ()
    taps: int = 4
    constant_taps: bool = False

    def __post_init__(self):
        if not 1 <= self.taps <= MAX_TAPS:
            raise ValueError(f"{self.function}: taps must be 1 to {MAX_TAPS}, not {self.taps}")

    def snippet_paths(self) -> list[Path]:
        """The snippet files, in include order."""
        return [s if isinstance(s, Path) else glsl_dir() / s for s in self.snippets]


@dataclass(frozen=True)
class ModelSpec:
    """Everything btfcl knows about one model.

    ``fitter`` fits it (:class:`btfcl.models.fitter.ModelFitter`), ``decoder`` reads its
    output back (:class:`btfcl.models.decoder.FittedModel`). ``storage(parameters, shape)``
    counts its values and bytes per texel by the paper's rule for data of ``shape``
    (V, L, H, W, 3); ``label(options)`` names a setting briefly. ``check(options, shape)``
    raises BtfclError for options the data cannot take (more PCA components than lights,
    say). ``trials`` are the settings ``auto`` tries, cheapest first, each fitted to
    ``trial_texels`` texels.
    """

    name: str
    title: str
    fitter: type[ModelFitter]
    decoder: type[FittedModel]
    options: tuple[Option, ...]
    storage: Callable[[dict, tuple[int, ...]], dict]
    label: Callable[[dict], str]
    glsl: GlslSide
    check: Callable[[dict, tuple[int, ...]], None] = lambda options, shape: None
    trials: tuple[dict, ...] = ()
    trial_texels: int = 256
    option_names: frozenset[str] = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "option_names", frozenset(o.name for o in self.options))

    def check_options(self, given: dict) -> dict:
        """The options with defaults filled in; OptionError for an unknown option or a value
        of the wrong type or out of range."""
        unknown = sorted(set(given) - self.option_names)
        if unknown:
            raise OptionError(f"{unknown[0]!r} is not an option of {self.name}; it takes "
                              f"{', '.join(sorted(self.option_names)) or 'none'}")
        return {o.name: o.check(given[o.name]) if o.name in given else o.default
                for o in self.options}
