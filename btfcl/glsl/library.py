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
from btfcl.glsl.source import texture_arrays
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


def sampler_arrays(manifests: list[dict]) -> dict[str, int]:
    """Per sampler-array macro of the materials' models (``BTF_PCA_ARRAYS``, say) the most
    texture arrays any material needs."""
    lengths: dict[str, int] = {}
    for manifest in manifests:
        for texture in get_spec(manifest["model"]).glsl.textures:
            if texture.arrays_macro:
                lengths[texture.arrays_macro] = max(lengths.get(texture.arrays_macro, 1),
                                                    texture_arrays(manifest, texture.name))
    return lengths


def scene_library(models: set[str], arrays: dict[str, int] | None = None,
                  title: str = "") -> str:
    """The GLSL include for a scene whose materials use ``models``; ``arrays``: per
    sampler-array macro the most texture arrays a material needs (1 where not given)."""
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
    macros = dict.fromkeys(t.arrays_macro for side in sides for t in side.textures
                           if t.arrays_macro)
    out += [f"#define {macro} {(arrays or {}).get(macro, 1)}" for macro in macros]
    for path in files:
        out.append("")
        out += [line for s in parsed[path] if not s.name or s.name in kept for line in s.lines]
    text = "\n".join(out) + "\n"
    return re.sub(r"\n{3,}", "\n\n", text)
