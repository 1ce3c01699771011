"""Host side of the GLSL runtime: shader sources for a fitted model, and moderngl loading.

``fragment_source(manifest, target)`` assembles a complete fragment shader (version and
precision lines, configuration macros, the ``runtime_glsl`` snippets the model needs, resource
declarations and a ``main`` that evaluates the model at ``gl_FragCoord``) for GLSL 330 core
(``"330"``), GLSL ES 300 (``"es300"``) or Vulkan GLSL 450 (``"vk450"``). Engines write their
own host code the same way; the snippets declare no resources. ``RuntimeModel`` uploads an
output folder's textures to a moderngl context and renders the model into a float texture,
which the tests compare with the NumPy reference decoder.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from btfcl.core.errors import BtfclError
from btfcl.core.resources import glsl_dir
from btfcl.output.model import read_manifest, read_textures

TARGETS = {
    "330": "#version 330 core\n",
    "es300": ("#version 300 es\nprecision highp float;\nprecision highp int;\n"
              "precision highp sampler2DArray;\nprecision highp usampler2D;\n"),
    "vk450": "#version 450\n",
}
SNIPPETS = {"pca": ("btf_common.glsl", "btf_pca.glsl"),
            "lpca": ("btf_common.glsl", "btf_lpca.glsl"),
            **{m: ("btf_common.glsl", "btf_lobes.glsl") for m in ("laf", "slaf", "rf")}}
DIRECTION_TEXTURES = ("lookup_views", "triangles_views", "lookup_lights", "triangles_lights")
# the direction textures each model's runtime looks up: LAF is analytic in both directions,
# SLAF and RF blend measured views only
SAMPLED_DIRECTIONS = {"pca": DIRECTION_TEXTURES, "lpca": DIRECTION_TEXTURES,
                      "laf": (), "slaf": DIRECTION_TEXTURES[:2], "rf": DIRECTION_TEXTURES[:2]}

LOBE_TEXTURES = {"laf": ("albedo", "lobes"), "slaf": ("albedo", "lobes", "scale"),
                 "rf": ("albedo", "lobes")}

VERTEX_SHADER = """#version 330 core
in vec2 position;
void main() { gl_Position = vec4(position, 0.0, 1.0); }
"""


@dataclass(frozen=True)
class Sampler:
    """A sampler the host declares: texture name, GLSL type and array length (0: none)."""

    texture: str
    glsl_type: str
    count: int = 0

    @property
    def uniform(self) -> str:
        return f"btf_{self.texture}"


def samplers(manifest: dict, library: str | None = None) -> list[Sampler]:
    """The samplers a model's host code declares, in texture-unit order; with a scene
    ``library``, PCA's Eigen-Texture array has the length the library defines."""
    textures = manifest["textures"]
    model = manifest["model"]
    direction = [Sampler(name, "usampler2D" if name.startswith("lookup") else "sampler2DArray")
                 for name in SAMPLED_DIRECTIONS.get(model, ())]
    if model == "pca":
        arrays = len(textures["eigen"]["files"])
        if library is not None:
            arrays = library_pca_arrays(library, arrays)
        own = [Sampler("eigen", "sampler2DArray", arrays), Sampler("weights", "sampler2DArray")]
    elif model == "lpca":
        own = [Sampler("clusters", "usampler2D"), Sampler("weights", "sampler2DArray"),
               Sampler("bases", "sampler2DArray")]
    elif model in LOBE_TEXTURES:
        own = [Sampler(name, "sampler2DArray") for name in LOBE_TEXTURES[model]]
    else:
        raise BtfclError(f"the GLSL runtime has no evaluation for model {model!r}")
    return own + direction


def model_call(manifest: dict, params: str, view: str = "", light: str = "") -> str:
    """The snippet call evaluating the model; ``params`` prefixes the scalar uniforms
    (``btf_`` for plain uniforms, ``btf.`` for Vulkan's uniform block); ``view`` and
    ``light`` are the direction expressions (default: the ``view`` and ``light`` uniforms)."""
    model = manifest["model"]
    directions = "".join(f"btf_{n}, " for n in SAMPLED_DIRECTIONS.get(model, ()))
    tail = (f"uv, normalize({view or params + 'view'}), "
            f"normalize({light or params + 'light'})")
    if model == "pca":
        return (f"btf_pca(btf_eigen, btf_weights, {directions}{params}size, "
                f"{params}components, {params}lights, {tail})")
    if model in LOBE_TEXTURES:
        own = ", ".join(f"btf_{name}" for name in LOBE_TEXTURES[model])
        return f"btf_{model}({own}, {directions}{params}size, {params}lobe_count, {tail})"
    return (f"btf_lpca(btf_clusters, btf_weights, btf_bases, {directions}{params}size, "
            f"{params}components, {params}views, {params}lights, {tail})")


def snippets(model: str) -> str:
    """The ``runtime_glsl`` sources a model needs, in dependency order."""
    return "\n".join((glsl_dir() / name).read_text() for name in SNIPPETS[model])


def library_pca_arrays(library: str, needed: int) -> int:
    """The Eigen-Texture arrays a scene library's PCA functions take (``BTF_PCA_ARRAYS``);
    BtfclError when a material needs more."""
    match = re.search(r"^#define BTF_PCA_ARRAYS (\d+)", library, re.MULTILINE)
    if match is None:
        raise BtfclError("the scene library has no PCA evaluation")
    arrays = int(match.group(1))
    if arrays < needed:
        raise BtfclError(f"the scene library's PCA takes {arrays} Eigen-Texture arrays; the "
                         f"material has {needed}")
    return arrays


def defines(manifest: dict) -> str:
    """Configuration macros for the snippets, from the manifest."""
    if manifest["model"] == "pca":
        return f"#define BTF_PCA_ARRAYS {len(manifest['textures']['eigen']['files'])}\n"
    return ""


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
    if target == "vk450":
        declarations = ("layout(std140, set = 0, binding = 0) uniform BtfParameters {\n"
                        "    vec4 view;\n    vec4 light;\n    ivec2 size;\n    int components;"
                        "\n    int views;\n    int lights;\n    int lobe_count;\n} btf;\n")
        for binding, s in enumerate(declared, start=1):
            suffix = f"[{s.count}]" if s.count else ""
            declarations += (f"layout(set = 0, binding = {binding}) uniform {s.glsl_type} "
                             f"{s.uniform}{suffix};\n")
        declarations += "layout(location = 0) out vec4 btf_color;\n"
        call = model_call(manifest, "btf.", "btf.view.xyz", "btf.light.xyz")
        size = "btf.size"
    else:
        declarations = ("uniform vec3 btf_view;\nuniform vec3 btf_light;\nuniform ivec2 "
                        "btf_size;\nuniform int btf_components;\nuniform int btf_views;\n"
                        "uniform int btf_lights;\nuniform int btf_lobe_count;\n")
        for s in declared:
            suffix = f"[{s.count}]" if s.count else ""
            declarations += f"uniform {s.glsl_type} {s.uniform}{suffix};\n"
        declarations += "out vec4 btf_color;\n"
        call = model_call(manifest, "btf_")
        size = "btf_size"
    if frame is not None:
        size = f"ivec2({int(frame[0])}, {int(frame[1])})"
    main = (f"void main() {{\n    vec2 uv = gl_FragCoord.xy / vec2({size});\n"
            f"    btf_color = vec4({call}, 1.0);\n}}\n")
    code = defines(manifest) + snippets(manifest["model"]) if library is None else library
    return TARGETS[target] + code + "\n" + declarations + main


def standalone_context():
    """A headless moderngl context (EGL), or a BtfclError saying what is missing."""
    import moderngl

    try:
        return moderngl.create_context(standalone=True, backend="egl", require=330)
    except Exception as error:   # moderngl raises plain exceptions when EGL is missing
        raise BtfclError(
            f"no headless OpenGL 3.3 context ({error}); install Mesa's EGL "
            "(Debian: libegl1 libgl1-mesa-dri)"
        ) from None


class RuntimeModel:
    """A fitted model's textures on a moderngl context, with a program that evaluates it."""

    def __init__(self, ctx, path: str | Path, library: str | None = None):
        import moderngl

        self.ctx = ctx
        self.path = Path(path)
        self.library = library
        self.manifest = read_manifest(self.path)
        self.height, self.width = int(self.manifest["height"]), int(self.manifest["width"])
        textures = read_textures(self.path, self.manifest)
        self.samplers = samplers(self.manifest, library)
        self.textures = {}
        for sampler in self.samplers:
            texture = textures[sampler.texture]
            uploaded = []
            for array in texture.arrays:
                layers, rows, cols, channels = array.shape
                dtype = {"half": "f2", "float": "f4", "uint": "u4"}[texture.precision]
                if sampler.glsl_type == "usampler2D":
                    gl_texture = ctx.texture((cols, rows), channels, array[0].tobytes(),
                                             dtype=dtype)
                else:
                    gl_texture = ctx.texture_array((cols, rows, layers), channels,
                                                   array.tobytes(), dtype=dtype)
                gl_texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
                uploaded.append(gl_texture)
            self.textures[sampler.texture] = uploaded
        self.program = ctx.program(vertex_shader=VERTEX_SHADER,
                                   fragment_shader=fragment_source(self.manifest, "330",
                                                                   library=library))
        quad = np.array([-1, -1, 1, -1, -1, 1, 1, 1], dtype="f4")
        self._vertices = ctx.buffer(quad.tobytes())
        self._quad = ctx.vertex_array(self.program, [(self._vertices, "2f", "position")])
        self._target = ctx.texture((self.width, self.height), 4, dtype="f4")
        self._framebuffer = ctx.framebuffer(color_attachments=[self._target])
        self._bind(self.program)

    def _bind(self, program) -> None:
        unit = 0
        for sampler in self.samplers:
            units = []
            for texture in self.textures[sampler.texture]:
                texture.use(location=unit)
                units.append(unit)
                unit += 1
            if sampler.uniform in program:
                uniform = program[sampler.uniform]
                # a scene library's sampler array may be longer than this model needs
                padded = units + units[:1] * (uniform.array_length - len(units))
                uniform.value = padded if uniform.array_length > 1 else units[0]
        parameters = self.manifest["parameters"]
        values = {"btf_size": (self.width, self.height),
                  "btf_components": int(parameters.get("components", 0)),
                  "btf_lobe_count": int(parameters.get("lobes", 0)),
                  "btf_views": len(self.manifest["views"]["theta_deg"]),
                  "btf_lights": len(self.manifest["lights"]["theta_deg"])}
        for name, value in values.items():
            if name in program:
                program[name].value = value

    def release(self) -> None:
        """Free the textures, buffers and program on the context."""
        for textures in self.textures.values():
            for texture in textures:
                texture.release()
        for resource in (self._quad, self._vertices, self._framebuffer, self._target,
                         self.program):
            resource.release()
        self.textures = {}

    def render(self, view, light) -> np.ndarray:
        """The model for unit directions ``view`` and ``light`` at every texel: float32
        (H, W, 3), rows top to bottom like the material."""
        self.program["btf_view"].value = tuple(float(x) for x in view)
        self.program["btf_light"].value = tuple(float(x) for x in light)
        self._bind(self.program)
        self._framebuffer.use()
        self._quad.render(mode=self.ctx.TRIANGLE_STRIP)
        pixels = np.frombuffer(self._framebuffer.read(components=4, dtype="f4"), "f4")
        return pixels.reshape(self.height, self.width, 4)[::-1, :, :3].copy()

    def frame_seconds(self, view, light, frame: tuple[int, int] = (512, 512),
                      frames: int = 20) -> float:
        """Mean wall-clock seconds to render one ``frame`` (width, height) covered by the
        material, for unit directions ``view`` and ``light``: ``frames`` frames after one
        warm-up frame, the context finished before the clock stops."""
        program = self.ctx.program(vertex_shader=VERTEX_SHADER, fragment_shader=fragment_source(
            self.manifest, "330", frame=frame, library=self.library))
        quad = self.ctx.vertex_array(program, [(self._vertices, "2f", "position")])
        target = self.ctx.texture(frame, 4, dtype="f4")
        framebuffer = self.ctx.framebuffer(color_attachments=[target])
        try:
            program["btf_view"].value = tuple(float(x) for x in view)
            program["btf_light"].value = tuple(float(x) for x in light)
            self._bind(program)
            framebuffer.use()
            quad.render(mode=self.ctx.TRIANGLE_STRIP)
            self.ctx.finish()
            start = time.perf_counter()
            for _ in range(frames):
                quad.render(mode=self.ctx.TRIANGLE_STRIP)
            self.ctx.finish()
            return (time.perf_counter() - start) / frames
        finally:
            for resource in (quad, framebuffer, target, program):
                resource.release()


def load_scene(ctx, folder: str | Path) -> dict[str, RuntimeModel]:
    """Every material of a scene built by ``btfcl build``, on a moderngl context, each
    with a program compiled from the scene's own ``scene.glsl``."""
    import json

    folder = Path(folder)
    try:
        scene = json.loads((folder / "scene.json").read_text())
        if scene.get("format") != "btfcl-scene" or scene.get("schema_version") != 1:
            raise ValueError("scene.json is not btfcl-scene schema 1")
        library = (folder / scene["library"]).read_text()
        paths = {name: folder / entry["path"] for name, entry in scene["materials"].items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as error:
        raise BtfclError(f"{folder}: not a complete scene build ({error})") from None
    return {name: RuntimeModel(ctx, path, library) for name, path in paths.items()}

