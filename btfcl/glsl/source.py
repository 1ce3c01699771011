"""Shader sources for a fitted model, from its spec's GLSL side
(:class:`btfcl.models.spec.GlslSide`).

``fragment_source(manifest, target)`` assembles a complete fragment shader (version and
precision lines, configuration macros, the ``runtime_glsl`` snippets the model needs, resource
declarations and a ``main`` that evaluates the model at ``gl_FragCoord``) for GLSL 330 core
(``"330"``), GLSL ES 300 (``"es300"``) or Vulkan GLSL 450 (``"vk450"``). Engines write their
own host code the same way; the snippets declare no resources.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from btfcl.core.errors import BtfclError
from btfcl.models.registry import get_spec
from btfcl.models.spec import SIZE, GlslSide, Scalar
from btfcl.output.model import direction_texture_names

TARGETS = {
    "330": "#version 330 core\n",
    "es300": ("#version 300 es\nprecision highp float;\nprecision highp int;\n"
              "precision highp sampler2DArray;\nprecision highp usampler2D;\n"),
    "vk450": "#version 450\n",
}


@dataclass(frozen=True)
class Sampler:
    """A sampler the host declares: texture name, GLSL type and array length (0: none)."""

    texture: str
    glsl_type: str
    count: int = 0

    @property
    def uniform(self) -> str:
        return f"btf_{self.texture}"

    def declaration(self, prefix: str = "") -> str:
        """``uniform TYPE btf_NAME[COUNT];`` after a layout ``prefix``."""
        suffix = f"[{self.count}]" if self.count else ""
        return f"{prefix}uniform {self.glsl_type} {self.uniform}{suffix};"


def glsl_side(manifest: dict) -> GlslSide:
    """The GLSL side of the manifest's model."""
    return get_spec(manifest["model"]).glsl


def texture_arrays(manifest: dict, texture: str) -> int:
    """The texture arrays an output's texture spans (the files listed for it)."""
    return len(manifest["textures"][texture]["files"])


def library_arrays(library: str, macro: str, needed: int) -> int:
    """The sampler-array length ``macro`` that a scene library defines; BtfclError when the
    library has none or a material needs more."""
    match = re.search(rf"^#define {macro} (\d+)", library, re.MULTILINE)
    if match is None:
        raise BtfclError(f"the scene library does not define {macro}: it has no evaluation "
                         "of this model")
    arrays = int(match.group(1))
    if arrays < needed:
        raise BtfclError(f"the scene library's {macro} is {arrays}; the material has {needed} "
                         "texture arrays")
    return arrays


def samplers(manifest: dict, library: str | None = None) -> list[Sampler]:
    """The samplers a model's host code declares, in texture-unit and argument order: the
    model's textures, then each direction set's lookup and triangle textures. A texture
    spanning several arrays is a sampler array as long as the output needs, or with a scene
    ``library`` as long as the library's macro says."""
    side = glsl_side(manifest)
    own = []
    for texture in side.textures:
        count = 0
        if texture.arrays_macro:
            count = texture_arrays(manifest, texture.name)
            if library is not None:
                count = library_arrays(library, texture.arrays_macro, count)
        own.append(Sampler(texture.name, texture.glsl_type, count))
    directions = []
    for name in side.directions:
        lookup, triangles = direction_texture_names(name)
        directions += [Sampler(lookup, "usampler2D"), Sampler(triangles, "sampler2DArray")]
    return own + directions


def scalars(manifest: dict) -> list[Scalar]:
    """The size uniforms of the host code: the material's size (the host needs it for uv),
    then the model's other size arguments."""
    return [SIZE] + [s for s in glsl_side(manifest).scalars if s.name != SIZE.name]


def scalar_values(manifest: dict) -> dict[str, int | tuple[int, int]]:
    """The host's size uniforms (``btf_<name>``) with their values from the manifest."""
    return {s.name: s.value(manifest) for s in scalars(manifest)}


def model_call(manifest: dict, params: str, view: str = "", light: str = "") -> str:
    """The snippet call evaluating the model; ``params`` prefixes the size arguments
    (``btf_`` for plain uniforms, ``btf.`` for Vulkan's uniform block); ``view`` and
    ``light`` are the direction expressions (default: the ``view`` and ``light`` uniforms)."""
    side = glsl_side(manifest)
    arguments = [s.uniform for s in samplers(manifest)]
    arguments += [f"{params}{s.name}" for s in side.scalars]
    arguments += ["uv", f"normalize({view or params + 'view'})",
                  f"normalize({light or params + 'light'})"]
    return f"{side.function}({', '.join(arguments)})"


def snippets(model: str) -> str:
    """The ``runtime_glsl`` sources a model needs, in dependency order."""
    return "\n".join(path.read_text() for path in get_spec(model).glsl.snippet_paths())


def defines(manifest: dict) -> str:
    """Configuration macros for the snippets, from the manifest: the length of each sampler
    array."""
    return "".join(f"#define {t.arrays_macro} {texture_arrays(manifest, t.name)}\n"
                   for t in glsl_side(manifest).textures if t.arrays_macro)


def fragment_source(manifest: dict, target: str = "330",
                    frame: tuple[int, int] | None = None, library: str | None = None) -> str:
    """A complete fragment shader that writes the model's RGB for each pixel of a W x H
    target (pixel centres at the texels' uv), for the view and light set as uniforms; with
    ``frame`` (width, height) the material instead covers a target of that size. The model's
    code comes from the ``runtime_glsl`` snippets, or from a scene's ``library``
    (``scene.glsl``)."""
    if target not in TARGETS:
        raise BtfclError(f"unknown GLSL target {target!r}; choose {', '.join(TARGETS)}")
    declared = samplers(manifest, library)
    sizes = scalars(manifest)
    if target == "vk450":
        members = "".join(f"    {s.glsl_type} {s.name};\n" for s in sizes)
        lines = ["layout(std140, set = 0, binding = 0) uniform BtfParameters {\n"
                 f"    vec4 view;\n    vec4 light;\n{members}}} btf;"]
        lines += [s.declaration(f"layout(set = 0, binding = {binding}) ")
                  for binding, s in enumerate(declared, start=1)]
        lines.append("layout(location = 0) out vec4 btf_color;")
        call = model_call(manifest, "btf.", "btf.view.xyz", "btf.light.xyz")
        size = "btf.size"
    else:
        lines = ["uniform vec3 btf_view;", "uniform vec3 btf_light;"]
        lines += [f"uniform {s.glsl_type} btf_{s.name};" for s in sizes]
        lines += [s.declaration() for s in declared]
        lines.append("out vec4 btf_color;")
        call = model_call(manifest, "btf_")
        size = "btf_size"
    if frame is not None:
        size = f"ivec2({int(frame[0])}, {int(frame[1])})"
    main = (f"void main() {{\n    vec2 uv = gl_FragCoord.xy / vec2({size});\n"
            f"    btf_color = vec4({call}, 1.0);\n}}\n")
    code = defines(manifest) + snippets(manifest["model"]) if library is None else library
    return TARGETS[target] + code + "\n" + "\n".join(lines) + "\n" + main
