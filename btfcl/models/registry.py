"""The models btfcl knows, by name: the built-in five and any registered with
:func:`register`. Every consumer of a model's spec (command line, scene manifest, ``auto``,
GLSL host, shader costs, benchmarks) looks it up here."""

from __future__ import annotations

import hashlib
import inspect
from pathlib import Path

from btfcl.core.errors import BtfclError
from btfcl.core.resources import glsl_dir, kernel_dir
from btfcl.models import laf, lpca, pca, rf, slaf
from btfcl.models.spec import ModelSpec

_SPECS: dict[str, ModelSpec] = {s.name: s for s in (laf.SPEC, slaf.SPEC, rf.SPEC, pca.SPEC,
                                                    lpca.SPEC)}


def specs() -> dict[str, ModelSpec]:
    """Every model's spec, by name, in the order the built-ins are listed (cheapest to render
    first), registered models last."""
    return dict(_SPECS)


def get_spec(name: str) -> ModelSpec:
    """The spec of model ``name``; BtfclError naming the models there are."""
    try:
        return _SPECS[name]
    except KeyError:
        raise BtfclError(f"unknown model {name!r}; btfcl knows {', '.join(_SPECS)}") from None


def register(spec: ModelSpec) -> None:
    """Make ``spec``'s model known to every part of btfcl (for models defined outside it)."""
    if spec.name in _SPECS:
        raise BtfclError(f"a model named {spec.name!r} is already registered")
    _SPECS[spec.name] = spec


def unregister(name: str) -> None:
    """Forget a model added with :func:`register`."""
    get_spec(name)
    del _SPECS[name]


def model_digest(name: str) -> str:
    """Digest of the files that define model ``name`` outside btfcl's own sources (those
    :func:`software_digest` covers): a registered model's modules and GLSL snippets."""
    spec = get_spec(name)
    own = (Path(__file__).resolve().parents[1], kernel_dir().resolve(), glsl_dir().resolve())
    files = {Path(inspect.getsourcefile(kind)).resolve() for kind in (spec.fitter, spec.decoder)}
    files |= {path.resolve() for path in spec.glsl.snippet_paths()}
    h = hashlib.blake2b(digest_size=16)
    for path in sorted(f for f in files if not any(f.is_relative_to(d) for d in own)):
        h.update(str(path).encode())
        h.update(path.read_bytes())
    return h.hexdigest()
