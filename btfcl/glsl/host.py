"""The moderngl host of the GLSL runtime: ``RuntimeModel`` uploads an output folder's
textures to a moderngl context and renders the model into a float texture with a shader from
:mod:`btfcl.glsl.source`; the tests compare it with the NumPy reference decoder."""

from __future__ import annotations

import time
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from btfcl.core.directions import unit_direction
from btfcl.core.errors import BtfclError
from btfcl.core.precision import DTYPES
from btfcl.glsl.filtering import bilinear_corners, texel_of
from btfcl.glsl.gl_levels import write_levels
from btfcl.glsl.lights import Light
from btfcl.glsl.source import (
    fragment_source,
    mesh_fragment_source,
    samplers,
    scalar_values,
)
from btfcl.models.decoder import FittedModel
from btfcl.output.model import mip_levels, read_manifest, read_textures

VERTEX_SHADER = """#version 330 core
in vec2 position;
void main() { gl_Position = vec4(position, 0.0, 1.0); }
"""
Vector = tuple[float, float, float]
# a square of the plane z = 0 (normal +z, u along +x, mesh uv 0..1 across it) from corner
# (x, y) with sides `side`, for the mesh shader; `matrix` takes world points to clip space
PLANE_VERTEX_SHADER = """#version 330 core
in vec2 position;
uniform mat4 matrix;
uniform vec2 corner;
uniform float side;
out vec3 btf_world_position;
out vec3 btf_world_normal;
out vec4 btf_world_tangent;
out vec2 btf_mesh_uv;
void main() {
    btf_mesh_uv = position * 0.5 + 0.5;
    btf_world_position = vec3(corner + btf_mesh_uv * side, 0.0);
    btf_world_normal = vec3(0.0, 0.0, 1.0);
    btf_world_tangent = vec4(1.0, 0.0, 0.0, 1.0);
    gl_Position = matrix * vec4(btf_world_position, 1.0);
}
"""
# the unit square seen straight on, filling the target: each pixel a texel centre
UNIT_SQUARE = {"matrix": (2.0, 0.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0,
                          -1.0, -1.0, 0.0, 1.0),
               "corner": (0.0, 0.0), "side": 1.0}


@dataclass(frozen=True)
class PlaneView:
    """A material tiled ``tiles`` times across the square [-extent, extent]^2 of the plane
    z = 0 (normal +z, u along +x), seen from ``camera`` towards ``target`` through a
    perspective of ``fov_deg`` degrees vertically."""

    camera: tuple[float, float, float]
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tiles: float = 1.0
    extent: float = 1.0
    fov_deg: float = 45.0

    def uniforms(self, pixels: tuple[int, int]) -> dict:
        """The plane vertex shader's uniforms for an image of ``pixels`` (W, H)."""
        return {"matrix": tuple(np.asarray(self.matrix(pixels), "f4").T.ravel()),
                "corner": (-float(self.extent), -float(self.extent)),
                "side": 2.0 * float(self.extent)}

    def matrix(self, pixels: tuple[int, int]) -> np.ndarray:
        """The world-to-clip matrix (4, 4) for an image of ``pixels`` (W, H)."""
        eye, target = np.asarray(self.camera, float), np.asarray(self.target, float)
        forward = unit_direction(target - eye, "the view from the camera to the target")
        right = np.cross(forward, (0.0, 0.0, 1.0))
        if np.linalg.norm(right) < 1e-9:               # looking straight down: y is up
            right = np.cross(forward, (0.0, 1.0, 0.0))
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        look = np.eye(4)
        look[:3, :3] = np.stack([right, up, -forward])
        look[:3, 3] = -look[:3, :3] @ eye
        far = 4.0 * (np.linalg.norm(eye - target) + self.extent)
        near = far * 1e-4
        f = 1.0 / np.tan(np.radians(self.fov_deg) / 2)
        projection = np.array([[f * pixels[1] / pixels[0], 0, 0, 0], [0, f, 0, 0],
                               [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)],
                               [0, 0, -1, 0]])
        return projection @ look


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


# precisions whose level 0 gl_levels writes in their own format: moderngl 5 allocates
# snorm8 as unsigned bytes and has no shared-exponent RGB (rgb9e5, allocated as half here)
FORMATS_OF_OUR_OWN = ("snorm8", "rgb9e5")


def _gl_dtype(precision: str) -> str:
    """moderngl's data type of a texture of ``precision`` ("f2", "f4", "u2", "u4"; "ni1",
    signed normalised bytes, for snorm8), the one it is allocated with."""
    if precision == "snorm8":
        return "ni1"
    dtype = np.dtype(DTYPES[precision])
    return f"{dtype.kind}{dtype.itemsize}"


def _set_directions(program, view, light) -> None:
    """The view and light uniforms, made unit, where the program uses them (a model may
    ignore one); DirectionError for a vector without a direction."""
    for name, value in (("btf_view", view), ("btf_light", light)):
        direction = unit_direction(value, name.removeprefix("btf_"))
        if name in program:
            program[name].value = tuple(float(x) for x in direction)


def pixel_uv(width: int, height: int) -> np.ndarray:
    """The uv of the pixel centres of a W x H image, rows top to bottom: (H, W, 2)."""
    rows, cols = np.mgrid[0:height, 0:width]
    return np.stack([(cols + 0.5) / width, 1.0 - (rows + 0.5) / height], axis=-1)


def plane_reference(decoder: FittedModel, camera: Vector, lights: list[Light], uv: np.ndarray,
                    filtering: str = "nearest", position: np.ndarray | None = None) -> np.ndarray:
    """The NumPy float64 reference of :meth:`RuntimeModel.render_plane` (and of
    :meth:`RuntimeModel.render_view`) at material coordinates ``uv`` (N, 2) on the plane
    z = 0 (normal +z, u along +x), at world points ``position`` (N, 3; default (u, v, 0)):
    per point the sum over ``lights`` of irradiance times the reference ``decoder`` (a
    :class:`btfcl.models.decoder.FittedModel`) at the point's view and light directions, at
    the texel holding it or blended over the four around it (``filtering`` "bilinear");
    (N, 3)."""
    uv = np.asarray(uv, np.float64)
    size = (decoder.width, decoder.height)
    if position is None:
        position = np.c_[uv, np.zeros(len(uv))]
    view = np.asarray(camera, np.float64) - position
    view /= np.linalg.norm(view, axis=-1, keepdims=True)
    if filtering == "nearest":
        corners, weights = uv[:, None, :], np.ones((len(uv), 1))
    else:
        corners, weights = bilinear_corners(uv, size)
    rows, cols = texel_of(corners, size)
    values = np.zeros((len(uv), 3))
    for light in lights:
        direction, irradiance = light.direction(position), light.irradiance(position)
        for n in range(len(uv)):
            for r, c, w in zip(rows[n], cols[n], weights[n], strict=True):
                value = decoder.render(view[n], direction[n], slice(r, r + 1), slice(c, c + 1))
                values[n] += w * irradiance[n] * value[0, 0]
    return values


class RuntimeModel:
    """A fitted model's textures on a moderngl context, with a program that evaluates it."""

    def __init__(self, ctx, path: str | Path, library: str | None = None):
        import moderngl

        self.ctx = ctx
        self.path = Path(path)
        self.library = library
        self.manifest = read_manifest(self.path)
        self.height, self.width = int(self.manifest["height"]), int(self.manifest["width"])
        self.levels = mip_levels(self.manifest)
        textures = read_textures(self.path, self.manifest)
        self.samplers = samplers(self.manifest, library)
        self.textures = {}
        for sampler in self.samplers:
            texture = textures[sampler.texture]
            uploaded = []
            for a, array in enumerate(texture.arrays):
                layers, rows, cols, channels = array.shape
                dtype = _gl_dtype(texture.precision)
                if not sampler.glsl_type.endswith("Array"):        # a plain 2D texture
                    gl_texture = ctx.texture((cols, rows), channels, array[0].tobytes(),
                                             dtype=dtype)
                else:
                    gl_texture = ctx.texture_array((cols, rows, layers), channels,
                                                   array.tobytes(), dtype=dtype)
                gl_texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
                levels = [level[a] for level in texture.levels]
                if texture.precision in FORMATS_OF_OUR_OWN:
                    write_levels(ctx, gl_texture, [array, *levels], first=0,
                                 precision=texture.precision)
                elif levels:
                    write_levels(ctx, gl_texture, levels)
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
        for name, value in scalar_values(self.manifest).items():
            if f"btf_{name}" in program:
                program[f"btf_{name}"].value = value

    def release(self) -> None:
        """Free the textures, buffers and program on the context."""
        for textures in self.textures.values():
            for texture in textures:
                texture.release()
        for resource in (self._quad, self._vertices, self._framebuffer, self._target,
                         self.program):
            resource.release()
        self.textures = {}

    def render(self, view, light, level: int = 0) -> np.ndarray:
        """The model for unit directions ``view`` and ``light`` at every texel of mip level
        ``level``: float32 (H / 2^level, W / 2^level, 3), rows top to bottom like the
        material."""
        if level:
            return self._render_level(view, light, level)
        _set_directions(self.program, view, light)
        self._bind(self.program)
        self._framebuffer.use()
        self._quad.render(mode=self.ctx.TRIANGLE_STRIP)
        pixels = np.frombuffer(self._framebuffer.read(components=4, dtype="f4"), "f4")
        return pixels.reshape(self.height, self.width, 4)[::-1, :, :3].copy()

    def _render_level(self, view, light, level: int) -> np.ndarray:
        """:meth:`render` at mip level ``level`` > 0, through a program of its own."""
        shader = fragment_source(self.manifest, "330", library=self.library, level=level)
        return self._render_source(shader, (self.width >> level, self.height >> level),
                                   view, light)

    def _render_source(self, shader: str, pixels: tuple[int, int], view, light) -> np.ndarray:
        """RGB (H, W, 3), rows top to bottom, of the fragment shader ``shader`` (a
        :func:`btfcl.glsl.source.fragment_source` of this model's) over a target of
        ``pixels`` (W, H), for unit directions ``view`` and ``light``."""
        width, height = pixels
        with self._pass(VERTEX_SHADER, shader, pixels) as (program, quad, framebuffer):
            _set_directions(program, view, light)
            self._bind(program)
            framebuffer.use()
            quad.render(mode=self.ctx.TRIANGLE_STRIP)
            values = np.frombuffer(framebuffer.read(components=4, dtype="f4"), "f4")
            return values.reshape(height, width, 4)[::-1, :, :3].copy()

    @contextmanager
    def _pass(self, vertex_shader: str, fragment_shader: str, pixels: tuple[int, int]):
        """(program, vertex array over the quad's vertices, framebuffer of a W x H float
        target) for one render pass, released when it ends."""
        with ExitStack() as owned:
            def release(resource):
                owned.callback(resource.release)
                return resource

            program = release(self.ctx.program(vertex_shader=vertex_shader,
                                               fragment_shader=fragment_shader))
            quad = release(self.ctx.vertex_array(program, [(self._vertices, "2f", "position")]))
            target = release(self.ctx.texture(pixels, 4, dtype="f4"))
            yield program, quad, release(self.ctx.framebuffer(color_attachments=[target]))

    def render_plane(self, camera: Vector, lights: list[Light],
                     pixels: tuple[int, int] | None = None,
                     filtering: str = "nearest", anisotropy: int | None = None) -> np.ndarray:
        """The material on the unit square of the plane z = 0 (point (u, v, 0) at uv, normal
        +z, u along +x) seen from the world position ``camera`` and lit by ``lights``,
        through :func:`btfcl.glsl.source.mesh_fragment_source` with ``filtering`` (and the
        level filters' taps at most, ``anisotropy``; default the model's), into an
        image of ``pixels`` (W, H; default the material's size, a pixel per texel centre):
        float32 (H, W, 3), rows top to bottom like the material (uv: :func:`pixel_uv`)."""
        pixels = pixels or (self.width, self.height)
        return self._draw_plane(UNIT_SQUARE, camera, lights, pixels, filtering, tiles=1.0,
                                anisotropy=anisotropy)[..., :3]

    def render_view(self, view: PlaneView, lights: list[Light], pixels: tuple[int, int],
                    filtering: str = "nearest", anisotropy: int | None = None) -> np.ndarray:
        """The material tiled over the plane of ``view``, seen in perspective and lit by
        ``lights``: float32 (H, W, 4) for ``pixels`` (W, H), rows top to bottom, alpha 1
        where the plane covers the pixel and 0 elsewhere. ``anisotropy``: the level filters'
        taps at most (default the model's; :func:`btfcl.glsl.source.mesh_fragment_source`)."""
        return self._draw_plane(view.uniforms(pixels), view.camera, lights, pixels, filtering,
                                view.tiles, anisotropy=anisotropy)

    def view_seconds(self, view: PlaneView, lights: list[Light], pixels: tuple[int, int],
                     filtering: str = "nearest", frames: int = 5,
                     anisotropy: int | None = None) -> float:
        """Mean wall-clock seconds of one frame of :meth:`render_view`: ``frames`` frames
        after a warm-up frame, the context finished before the clock stops."""
        return self._draw_plane(view.uniforms(pixels), view.camera, lights, pixels, filtering,
                                view.tiles, frames, anisotropy)

    def _draw_plane(self, placement: dict, camera: Vector, lights: list[Light],
                    pixels: tuple[int, int], filtering: str, tiles: float,
                    frames: int = 0, anisotropy: int | None = None) -> np.ndarray | float:
        """Draw a square of the plane z = 0 (``placement``: PLANE_VERTEX_SHADER's uniforms)
        through the mesh shader into a W x H float target: its RGBA image (H, W, 4), rows
        top to bottom, or with ``frames`` the mean seconds of a frame."""
        if not lights:
            raise BtfclError("a lit render needs at least one light")
        if len(pixels) != 2 or min(pixels) < 1:
            raise BtfclError(f"pixels must be a width and a height of at least 1, not {pixels}")
        width, height = pixels
        shader = mesh_fragment_source(self.manifest, "330", max_lights=len(lights),
                                      library=self.library, filtering=filtering,
                                      anisotropy=anisotropy)
        with self._pass(PLANE_VERTEX_SHADER, shader, pixels) as (program, quad, framebuffer):
            values = {"btf_camera": (*map(float, camera), 1.0),
                      "btf_uv_scale_offset": (float(tiles), float(tiles), 0.0, 0.0),
                      "btf_uv_rotation": 0.0, "btf_light_count": len(lights),
                      "btf_light_vectors": [light.vector for light in lights],
                      "btf_light_intensities": [(*light.rgb, 0.0) for light in lights],
                      "btf_levels": self.levels, **placement}
            for name, value in values.items():
                if name in program:
                    uniform = program[name]
                    # moderngl takes an array of one as its element
                    uniform.value = value[0] if isinstance(value, list) \
                        and uniform.array_length == 1 else value
            self._bind(program)
            framebuffer.use()
            framebuffer.clear(0.0, 0.0, 0.0, 0.0)
            quad.render(mode=self.ctx.TRIANGLE_STRIP)
            if frames:
                return self._mean_seconds(quad, frames)
            image = np.frombuffer(framebuffer.read(components=4, dtype="f4"), "f4")
            return image.reshape(height, width, 4)[::-1].copy()

    def frame_seconds(self, view, light, frame: tuple[int, int] = (512, 512),
                      frames: int = 20) -> float:
        """Mean wall-clock seconds to render one ``frame`` (width, height) covered by the
        material, for unit directions ``view`` and ``light``: ``frames`` frames after one
        warm-up frame, the context finished before the clock stops."""
        shader = fragment_source(self.manifest, "330", frame=frame, library=self.library)
        with self._pass(VERTEX_SHADER, shader, frame) as (program, quad, framebuffer):
            _set_directions(program, view, light)
            self._bind(program)
            framebuffer.use()
            quad.render(mode=self.ctx.TRIANGLE_STRIP)
            return self._mean_seconds(quad, frames)

    def _mean_seconds(self, quad, frames: int) -> float:
        """Mean wall-clock seconds of ``frames`` renders of ``quad`` after the warm-up one
        just drawn, the context finished before the clock starts and stops."""
        self.ctx.finish()
        start = time.perf_counter()
        for _ in range(frames):
            quad.render(mode=self.ctx.TRIANGLE_STRIP)
        self.ctx.finish()
        return (time.perf_counter() - start) / frames
