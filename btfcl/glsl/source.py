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
import textwrap
from dataclasses import dataclass

from btfcl.core.errors import BtfclError
from btfcl.core.resources import glsl_dir
from btfcl.models.registry import get_spec
from btfcl.models.spec import MAX_TAPS, SIZE, GlslSide, Scalar
from btfcl.output.model import direction_texture_names, mip_levels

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


def library_macro(library: str, macro: str) -> int | None:
    """The value a scene library defines for ``macro``; None where it defines none."""
    match = re.search(rf"^#define {macro} (\d+)", library, re.MULTILINE)
    return None if match is None else int(match.group(1))


def library_arrays(library: str, macro: str, needed: int) -> int:
    """The sampler-array length ``macro`` that a scene library defines; BtfclError when the
    library has none or a material needs more."""
    arrays = library_macro(library, macro)
    if arrays is None:
        raise BtfclError(f"the scene library does not define {macro}: it has no evaluation "
                         "of this model")
    if arrays < needed:
        raise BtfclError(f"the scene library's {macro} is {arrays}; the material has {needed} "
                         "texture arrays")
    return arrays


def check_library_bounds(manifest: dict, library: str) -> None:
    """BtfclError where a scene library bounds a loop of the model below the material's size
    (a library without the macro keeps the snippet's default, the largest allowed), or
    where one of the model's own macros differs from the material's value (a library
    without it has the snippet's default)."""
    side = glsl_side(manifest)
    for scalar in side.scalars:
        if scalar.bound_macro:
            bound, needed = library_macro(library, scalar.bound_macro), scalar.value(manifest)
            if bound is not None and bound < needed:
                raise BtfclError(f"the scene library's {scalar.bound_macro} is {bound}; the "
                                 f"material has {scalar.name} {needed}")
    for macro in side.macros:
        defined, needed = library_macro(library, macro.name), macro.value(manifest)
        value = macro.default if defined is None else defined
        if value != needed:
            raise BtfclError(f"the scene library's {macro.name} is {value}; the material has "
                             f"{needed}")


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


def model_call(manifest: dict, params: str, view: str = "", light: str = "",
               uv: str = "uv", level: str = "", taps: tuple[str, str] | None = None) -> str:
    """The snippet call evaluating the model; ``params`` prefixes the size arguments
    (``btf_`` for plain uniforms, ``btf.`` for Vulkan's uniform block); ``view``, ``light``
    and ``uv`` are the argument expressions (default: the ``view`` and ``light`` uniforms,
    the variable ``uv``); with ``level`` (an int expression) the call evaluates that mip
    level (the model's ``_level`` function); with ``taps`` (the uv segment and the tap count,
    as expressions) too, it averages that many taps along the segment at that level (the
    model's ``_taps`` function)."""
    side = glsl_side(manifest)
    arguments = [s.uniform for s in samplers(manifest)]
    arguments += [f"{params}{s.name}" for s in side.scalars]
    arguments += [uv, f"normalize({view or params + 'view'})",
                  f"normalize({light or params + 'light'})"]
    if taps is not None:
        return f"{side.function}_taps({', '.join([*arguments, level or '0', *taps])})"
    if level:
        return f"{side.function}_level({', '.join([*arguments, level])})"
    return f"{side.function}({', '.join(arguments)})"


def snippets(model: str) -> str:
    """The ``runtime_glsl`` sources a model needs, in dependency order."""
    return "\n".join(path.read_text() for path in get_spec(model).glsl.snippet_paths())


def snippet_macros(manifest: dict) -> dict[str, int]:
    """The snippets' configuration macros for one output, from its manifest: the length of
    each sampler array, each loop bound and the model's own macros."""
    side = glsl_side(manifest)
    macros = {t.arrays_macro: texture_arrays(manifest, t.name)
              for t in side.textures if t.arrays_macro}
    macros.update({s.bound_macro: s.value(manifest) for s in side.scalars if s.bound_macro})
    macros.update({m.name: m.value(manifest) for m in side.macros})
    return macros


def defines(manifest: dict) -> str:
    """The ``#define`` lines of :func:`snippet_macros`."""
    return "".join(f"#define {name} {value}\n" for name, value in snippet_macros(manifest).items())


def _resources(target: str, manifest: dict, library: str | None,
               members: list[tuple[str, str]]) -> tuple[list[str], str]:
    """Declarations of the host's uniforms ``members`` ((GLSL type, name[N]) each, then the
    size uniforms) and samplers, and the prefix they are read with: ``btf_`` for plain
    uniforms, ``btf.`` for Vulkan's std140 block ``BtfParameters`` (set 0, binding 0; the
    samplers bound from 1 on)."""
    members = members + [(s.glsl_type, s.name) for s in scalars(manifest)]
    declared = samplers(manifest, library)
    if target == "vk450":
        block = "".join(f"    {glsl_type} {name};\n" for glsl_type, name in members)
        lines = [f"layout(std140, set = 0, binding = 0) uniform BtfParameters {{\n{block}}} btf;"]
        lines += [s.declaration(f"layout(set = 0, binding = {binding}) ")
                  for binding, s in enumerate(declared, start=1)]
        return lines, "btf."
    lines = [f"uniform {glsl_type} btf_{name};" for glsl_type, name in members]
    return lines + [s.declaration() for s in declared], "btf_"


def _code(manifest: dict, library: str | None, *extra: str) -> str:
    """The snippets' code: the model's (or the scene ``library``), after the ``extra``
    snippet files."""
    helpers = "".join((glsl_dir() / name).read_text() for name in extra)
    if library is not None:
        function = glsl_side(manifest).function
        if f"{function}(" not in library:
            raise BtfclError(f"the scene library has no {function}, which a "
                             f"{manifest['model']} output needs: build a scene with such a "
                             "material, or leave the library out")
        check_library_bounds(manifest, library)
        return helpers + library
    return helpers + defines(manifest) + snippets(manifest["model"])


def _check_target(target: str) -> None:
    if target not in TARGETS:
        raise BtfclError(f"unknown GLSL target {target!r}; choose {', '.join(TARGETS)}")


def fragment_source(manifest: dict, target: str = "330",
                    frame: tuple[int, int] | None = None, library: str | None = None,
                    level: int = 0) -> str:
    """A complete fragment shader that writes the model's RGB for each pixel of a W x H
    target (pixel centres at the texels' uv), for the view and light set as uniforms; with
    ``frame`` (width, height) the material instead covers a target of that size; with
    ``level`` the model's mip level ``level`` covers a target of its size. The model's code
    comes from the ``runtime_glsl`` snippets, or from a scene's ``library``
    (``scene.glsl``)."""
    _check_target(target)
    if not 0 <= level <= mip_levels(manifest):
        raise BtfclError(f"mip level {level} requested; the output has levels 0 to "
                         f"{mip_levels(manifest)}")
    vulkan = target == "vk450"
    direction = "vec4" if vulkan else "vec3"
    lines, params = _resources(target, manifest, library,
                               [(direction, "view"), (direction, "light")])
    lines.append(f"{'layout(location = 0) ' if vulkan else ''}out vec4 btf_color;")
    suffix = ".xyz" if vulkan else ""
    call = model_call(manifest, params, f"{params}view{suffix}", f"{params}light{suffix}",
                      level=str(level) if level else "")
    size = f"btf_level_size({params}size, {level})" if level else f"{params}size"
    if frame is not None:
        size = f"ivec2({int(frame[0])}, {int(frame[1])})"
    main = (f"void main() {{\n    vec2 uv = gl_FragCoord.xy / vec2({size});\n"
            f"    btf_color = vec4({call}, 1.0);\n}}\n")
    return TARGETS[target] + _code(manifest, library) + "\n" + "\n".join(lines) + "\n" + main


FILTERS = ("nearest", "bilinear", "magnified", "mipmap", "trilinear")
LEVEL_FILTERS = ("mipmap", "trilinear")      # filters that read the mip levels
MESH_INPUTS = (("vec3", "world_position"), ("vec3", "world_normal"),
               ("vec4", "world_tangent"), ("vec2", "mesh_uv"))


def _shading(manifest: dict, p: str, filtering: str, anisotropy: int) -> tuple[str, str]:
    """The mesh shader's per-fragment set-up before the light loop and the loop's body
    summing one light (``irradiance`` times the model at ``view`` and ``light``), for
    ``filtering``."""
    nearest = f"color += irradiance * {model_call(manifest, p, 'view', 'light')};"
    corner = model_call(manifest, p, "view", "light", f"btf_bilinear_uv(uv, {p}size, k)")
    bilinear = ("for (int k = 0; k < 4; ++k)\n"
                f"    color += irradiance * btf_bilinear_weight(uv, {p}size, k)\n"
                f"             * {corner};")
    if filtering in ("nearest", "bilinear"):
        return "", {"nearest": nearest, "bilinear": bilinear}[filtering]
    if filtering == "magnified":
        return (f"    bool magnified = btf_lod(uv, {p}size) < 0.0;\n",
                f"if (magnified) {{\n{textwrap.indent(bilinear, '    ')}\n}} else {{\n"
                f"{textwrap.indent(nearest, '    ')}\n}}")
    # taps in a loop of constant length, or as many as the footprint needs
    constant = glsl_side(manifest).constant_taps
    segment = ("footprint.xy", str(anisotropy) if constant else "taps")
    low = model_call(manifest, p, "view", "light", level="low", taps=segment)
    averaged = f"color += irradiance * {low};"
    if filtering == "trilinear":
        high = model_call(manifest, p, "view", "light", level="low + 1", taps=segment)
        averaged = (f"color += irradiance * (1.0 - blend) * {low};\n"
                    f"if (blend > 0.0)\n    color += irradiance * blend * {high};")
    # "mipmap": per tap the coarsest level whose texels are no larger than the tap's share
    # of the footprint (a share short of a power of two by under 0.1% counts as it); the
    # nearest level (rounding) blurred the far plane more (docs/glsl-runtime.md)
    level = ("    int low = int(level + 1e-3);\n" if filtering == "mipmap" else
             "    int low = int(level);\n    float blend = level - float(low);\n")
    many = f"{anisotropy} tap{'s' * (anisotropy != 1)}"
    many = f"{many}, on every footprint," if constant else f"up to {many}"
    setup = (f"    vec4 footprint = btf_footprint(uv, {p}size);\n"
             f"    // {many} along the footprint's major axis, at the mip level of\n"
             "    // the larger of the footprint's minor side and its share per tap (a ratio\n"
             "    // within 0.1% of a whole number takes that many taps)\n"
             "    int taps = int(clamp(ceil(footprint.z / max(footprint.w, 1.0) - 1e-3), 1.0,\n"
             f"                         {float(anisotropy):.1f}));\n"
             "    float level = clamp(log2(max(footprint.z / float(taps), footprint.w)), 0.0,\n"
             f"                        float({p}levels));\n" + level)
    if filtering == "mipmap":
        # a footprint under a texel takes one tap at level 0, the nearest texel (constant
        # taps: all of them there, within about a texel)
        return setup, averaged
    return setup, (f"if (footprint.z < 1.0) {{\n{textwrap.indent(bilinear, '    ')}\n"
                   f"}} else {{\n{textwrap.indent(averaged, '    ')}\n}}")


def mesh_fragment_source(manifest: dict, target: str = "330", max_lights: int = 8,
                         library: str | None = None, srgb: bool = False,
                         filtering: str = "nearest", anisotropy: int | None = None) -> str:
    """A complete fragment shader for the material on a mesh, a template for engines: the
    vertex stage passes the world-space position, normal and glTF tangent and the mesh's uv
    (inputs ``btf_world_position``, ``btf_world_normal``, ``btf_world_tangent``,
    ``btf_mesh_uv``); uniforms ``camera`` (xyz: the eye's world position), the uv transform
    (``uv_scale_offset``: scale xy, offset zw; ``uv_rotation`` radians), and a light list of
    ``light_count`` <= ``max_lights`` lights (``light_vectors``: btf_lights.glsl's vec4,
    ``light_intensities``: rgb), each summed through the model. ``filtering``: "nearest"
    evaluates the texel holding the uv, "bilinear" blends the four around it
    (btf_filter.glsl; four model calls per light), "magnified" blends them only where the
    material is magnified (btf_lod < 0) and takes the nearest texel elsewhere. The level
    filters average up to ``anisotropy`` taps (default: the model's, GlslSide.taps; every
    footprint takes them all for a model with GlslSide.constant_taps, LAF) along the pixel's
    footprint (btf_footprint), at the mip level of the larger of its shorter side and its
    share per tap (uniform ``levels``: the manifest's ``mip_levels``), through the model's ``_taps``
    function: "mipmap" takes per tap the nearest texel of the coarsest level whose texels are
    no larger than the tap's share of the footprint (one call per light), "trilinear" blends
    the two levels around the taps' (two calls); where the whole footprint is under a texel,
    "mipmap" takes the nearest texel of level 0 (its constant taps, for such a model) and
    "trilinear" blends the four around the sample. Writes linear RGB, or with ``srgb`` the
    sRGB encoding of it clamped to [0, 1] (for a display)."""
    _check_target(target)
    if filtering not in FILTERS:
        raise BtfclError(f"unknown filtering {filtering!r}; choose {', '.join(FILTERS)}")
    if not 1 <= max_lights <= 64:
        raise BtfclError(f"max_lights must be between 1 and 64, not {max_lights}")
    anisotropy = glsl_side(manifest).taps if anisotropy is None else anisotropy
    if not 1 <= anisotropy <= MAX_TAPS:
        raise BtfclError(f"anisotropy must be between 1 and {MAX_TAPS} taps, not {anisotropy}")
    taps_function = f"{glsl_side(manifest).function}_taps("
    if filtering in LEVEL_FILTERS and library is not None and taps_function not in library:
        raise BtfclError(f"the scene library has no {taps_function[:-1]}, which the "
                         f"{filtering} filter calls: it predates it; build the scene again "
                         "(btfcl build)")
    vulkan = target == "vk450"
    members = [("vec4", "camera"), ("vec4", "uv_scale_offset"), ("float", "uv_rotation"),
               ("int", "light_count"), ("vec4", f"light_vectors[{max_lights}]"),
               ("vec4", f"light_intensities[{max_lights}]")]
    if filtering in LEVEL_FILTERS:
        members.append(("int", "levels"))
    lines, p = _resources(target, manifest, library, members)
    for location, (glsl_type, name) in enumerate(MESH_INPUTS):
        lines.append(f"{f'layout(location = {location}) ' if vulkan else ''}in {glsl_type} "
                     f"btf_{name};")
    lines.append(f"{'layout(location = 0) ' if vulkan else ''}out vec4 btf_color;")
    lod, shade = _shading(manifest, p, filtering, anisotropy)
    shade = textwrap.indent(shade, " " * 8)
    encode = ("    color = clamp(color, 0.0, 1.0);\n"
              "    color = mix(12.92 * color, 1.055 * pow(color, vec3(1.0 / 2.4)) - 0.055,\n"
              "                step(0.0031308, color));\n") if srgb else ""
    main = f"""void main() {{
    vec2 uv = btf_uv_transform(btf_mesh_uv, {p}uv_scale_offset.xy, {p}uv_scale_offset.zw,
                               {p}uv_rotation);
    mat3 frame = btf_local_frame(btf_world_normal, btf_world_tangent, {p}uv_scale_offset.xy,
                                 {p}uv_rotation);
    vec3 view = btf_to_local(frame, normalize({p}camera.xyz - btf_world_position));
{lod}    vec3 color = vec3(0.0);
    for (int i = 0; i < {max_lights}; ++i) {{
        if (i >= {p}light_count) break;
        vec3 light = btf_to_local(frame, btf_light_direction({p}light_vectors[i],
                                                             btf_world_position));
        vec3 irradiance = btf_light_irradiance({p}light_vectors[i],
                                               {p}light_intensities[i].rgb, btf_world_position);
{shade}
    }}
{encode}    btf_color = vec4(color, 1.0);
}}
"""
    code = _code(manifest, library, "btf_frame.glsl", "btf_lights.glsl", "btf_filter.glsl")
    return TARGETS[target] + code + "\n" + "\n".join(lines) + "\n" + main
