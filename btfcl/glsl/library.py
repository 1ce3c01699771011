"""``scene.glsl``: one include holding only the runtime code a scene's models reach.

The models' snippets (their specs' GLSL side) are split into their top-level functions (with
the comment lines directly above each); a function is kept when the entry point of a model the
scene uses (``btf_laf``, ``btf_pca``, ...) calls it, directly or through others. A scene of LAF
materials, for example, keeps no direction-interpolation code. Like the snippets, the include
declares no resources: its functions take samplers as parameters.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path

from btfcl.core.errors import BtfclError
from btfcl.glsl.source import glsl_side, snippet_macros
from btfcl.models import get_spec

_DEFINITION = re.compile(r"^[A-Za-z_]\w*\s+(btf_\w+)\s*\(")
_CALL = re.compile(r"\b(btf_\w+)\s*\(")


@dataclass
class Segment:
    """Consecutive lines of a snippet: a function definition (``name``) or other text."""

    lines: list[str]
    name: str = ""


def segments(text: str) -> list[Segment]:
    """A snippet's lines as function definitions and the text between them."""
    result: list[Segment] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        match = _DEFINITION.match(lines[i])
        if not match:
            result.append(Segment([lines[i]]))
            i += 1
            continue
        # the comment lines right above belong to the function
        comments: list[str] = []
        while result and not result[-1].name and result[-1].lines[0].startswith("//"):
            comments.insert(0, result.pop().lines[0])
        end = i
        while end < len(lines) and not lines[end].startswith("}"):
            end += 1
        if end == len(lines):
            raise BtfclError(f"runtime_glsl: function {match.group(1)} has no closing '}}' "
                             "at the start of a line")
        result.append(Segment(comments + lines[i:end + 1], match.group(1)))
        i = end + 1
    return result


def reachable(entries: set[str], functions: dict[str, str]) -> set[str]:
    """Names of the functions ``entries`` call, transitively, themselves included."""
    seen, stack = set(), [e for e in entries if e in functions]
    while stack:
        name = stack.pop()
        if name in seen:
            continue
        seen.add(name)
        stack += [c for c in _CALL.findall(functions[name]) if c in functions and c != name]
    return seen


def _include_order(lists: list[list[Path]]) -> list[Path]:
    """One include order of the snippet files of several models that keeps every model's
    order (each file after those its model lists before it), first appearance breaking
    ties; BtfclError when the models' orders contradict each other."""
    files = list(dict.fromkeys(path for paths in lists for path in paths))
    before = {path: set() for path in files}
    for paths in lists:
        for earlier, later in pairwise(paths):
            before[later].add(earlier)
    order: list[Path] = []
    while len(order) < len(files):
        ready = [p for p in files if p not in order and before[p] <= set(order)]
        if not ready:
            raise BtfclError("runtime_glsl: the models' snippet lists order "
                             f"{', '.join(p.name for p in files if p not in order)} in "
                             "contradicting ways")
        order.append(ready[0])
    return order


def scene_macros(manifests: list[dict]) -> dict[str, int]:
    """Per configuration macro of the materials' models the value of the scene library:
    for a sampler-array length or a loop bound (``BTF_PCA_ARRAYS``, ``BTF_MAX_LOBES``) the
    largest any material needs; a model's own macro (``BTF_MEASURED_THETA``) the value
    every material shares, BtfclError where they differ."""
    own = {m.name for manifest in manifests for m in glsl_side(manifest).macros}
    macros: dict[str, int] = {}
    for manifest in manifests:
        for name, value in snippet_macros(manifest).items():
            if name in own and macros.get(name, value) != value:
                raise BtfclError(f"the scene's materials need {name} {macros[name]} and "
                                 f"{value}: one scene library takes one value (for "
                                 "BTF_MEASURED_THETA, materials measured up to one "
                                 "elevation); build them as separate scenes")
            macros[name] = value if name in own else max(macros.get(name, 1), value)
    return macros


def scene_library(models: set[str], macros: dict[str, int] | None = None,
                  title: str = "") -> str:
    """The GLSL include for a scene whose materials use ``models``; ``macros``: per
    configuration macro the largest value a material needs (:func:`scene_macros`; a
    sampler-array length not given is 1, a loop bound not given the snippet's default)."""
    sides = [get_spec(model).glsl for model in sorted(models)]
    files = _include_order([side.snippet_paths() for side in sides])
    parsed = {path: segments(path.read_text()) for path in files}
    # each function's code without comments, where calls are looked for
    functions = {s.name: "\n".join(line.split("//")[0] for line in s.lines
                                   if not line.startswith("//"))
                 for parts in parsed.values() for s in parts if s.name}
    kept = reachable({side.function for side in sides}, functions)
    out = [f"// btfcl scene library{': ' + title if title else ''}. Models: "
           f"{', '.join(sorted(models))}. Generated by `btfcl build`; functions the scene "
           f"does not reach are left out ({len(functions) - len(kept)} of {len(functions)}).",
           "// It declares no resources: every btf_* function takes its samplers as "
           "parameters."]
    given = macros or {}
    arrays = dict.fromkeys(t.arrays_macro for side in sides for t in side.textures
                           if t.arrays_macro)
    bounds = dict.fromkeys(s.bound_macro for side in sides for s in side.scalars
                           if s.bound_macro in given)
    own = dict.fromkeys(m.name for side in sides for m in side.macros if m.name in given)
    out += [f"#define {macro} {given.get(macro, 1)}" for macro in [*arrays, *bounds, *own]]
    for path in files:
        out.append("")
        out += [line for s in parsed[path] if not s.name or s.name in kept for line in s.lines]
    text = "\n".join(out) + "\n"
    return re.sub(r"\n{3,}", "\n\n", text)
