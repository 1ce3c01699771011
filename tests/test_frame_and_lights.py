"""The mesh-to-material helpers of the GLSL runtime (btf_frame.glsl, btf_lights.glsl): their
NumPy references against analytic frames, and the GLSL against the references."""

import numpy as np
import pytest
from gl_support import check_compiles, context

from btfcl.core.errors import BtfclError
from btfcl.core.resources import glsl_dir
from btfcl.glsl.frame import local_frame, to_local, uv_transform
from btfcl.glsl.lights import Light
from btfcl.glsl.source import TARGETS

RADIUS = 0.7


def cylinder(u, v):
    """A cylinder of radius RADIUS parametrised by arc length u and height v (unit speed in
    both, so its (u, v) frame is orthonormal)."""
    theta = u / RADIUS
    return np.stack([RADIUS * np.cos(theta), RADIUS * np.sin(theta), v], axis=-1)


def mesh_attributes(u, v, mirrored: bool):
    """The mesh's normal and glTF tangent at mesh uv (u, v) of the cylinder, its mesh u
    running backwards along the arc where ``mirrored``."""
    sign = -1.0 if mirrored else 1.0
    theta = sign * u / RADIUS
    normal = np.stack([np.cos(theta), np.sin(theta), 0 * theta], axis=-1)
    tangent = sign * np.stack([-np.sin(theta), np.cos(theta), 0 * theta], axis=-1)
    w = np.full((*theta.shape, 1), sign)        # cross(n, t) is -dP/dv when mirrored
    return normal, np.concatenate([tangent, w], axis=-1)


def analytic_axes(u, v, mirrored, scale, rotation, step=1e-6):
    """dP/du' and dP/dv' of the material's uv' = transform(mesh uv), by central differences of
    the surface at the mesh uv each material uv comes from."""
    sign = -1.0 if mirrored else 1.0
    m = uv_transform(np.eye(2), scale, (0.0, 0.0), rotation)      # rows: images of e_u, e_v
    inverse = np.linalg.inv(m.T)                                   # uv' = m.T uv
    axes = []
    for e in np.eye(2):
        d = inverse @ (e * step)
        forward = cylinder(sign * (u + d[0]), v + d[1])
        backward = cylinder(sign * (u - d[0]), v - d[1])
        axes.append((forward - backward) / (2 * step))
    return axes


MAPPINGS = [(False, (1.0, 1.0), 0.0), (True, (1.0, 1.0), 0.0), (False, (1.0, 1.0), 0.7),
            (True, (2.0, 2.0), 2.5), (False, (-1.5, 1.5), -1.1), (True, (3.0, -3.0), 4.0)]


@pytest.mark.parametrize(("mirrored", "scale", "rotation"), MAPPINGS)
def test_frames_of_mirrored_and_rotated_mappings_are_the_analytic_ones(mirrored, scale,
                                                                       rotation, rng):
    u, v = rng.uniform(-3, 3, size=(2, 50))
    normal, tangent = mesh_attributes(u, v, mirrored)
    frame = local_frame(normal, tangent, scale, rotation)
    du, dv = analytic_axes(u, v, mirrored, scale, rotation)
    x = du / np.linalg.norm(du, axis=-1, keepdims=True)
    y = dv / np.linalg.norm(dv, axis=-1, keepdims=True)
    np.testing.assert_allclose(frame[..., 0], x, atol=1e-8)
    np.testing.assert_allclose(frame[..., 1], y, atol=1e-8)
    np.testing.assert_allclose(frame[..., 2], normal, atol=1e-12)
    w = rng.normal(size=(50, 3))
    expected = np.stack([np.sum(w * x, -1), np.sum(w * y, -1), np.sum(w * normal, -1)], -1)
    np.testing.assert_allclose(to_local(frame, w), expected, atol=1e-8)
    # the material's frame is right-handed exactly where its uv is not mirrored overall
    flips = mirrored ^ (scale[0] * scale[1] < 0)
    np.testing.assert_allclose(np.linalg.det(frame), -1.0 if flips else 1.0, atol=1e-9)


def test_a_non_uniform_scale_keeps_x_along_u_and_y_on_the_side_of_v(rng):
    u, v = rng.uniform(-3, 3, size=(2, 20))
    normal, tangent = mesh_attributes(u, v, False)
    frame = local_frame(normal, tangent, (1.0, 4.0), 0.4)
    du, dv = analytic_axes(u, v, False, (1.0, 4.0), 0.4)
    np.testing.assert_allclose(frame[..., 0], du / np.linalg.norm(du, axis=-1, keepdims=True),
                               atol=1e-8)
    assert np.all(np.sum(frame[..., 1] * dv, -1) > 0)
    np.testing.assert_allclose(np.einsum("...ij,...ik->...jk", frame, frame),
                               np.broadcast_to(np.eye(3), (20, 3, 3)), atol=1e-12)


def test_the_uv_transform_is_khr_texture_transform():
    # glTF's matrix: translation x rotation x scale, the rotation's GLSL columns (c, -s), (s, c)
    rotation = 0.3
    c, s = np.cos(rotation), np.sin(rotation)
    matrix = (np.array([[1, 0, 0.25], [0, 1, -0.5], [0, 0, 1]])
              @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) @ np.diag([2.0, 3.0, 1.0]))
    uv = np.array([[0.1, 0.2], [0.7, -0.4]])
    expected = (matrix @ np.c_[uv, np.ones(2)].T).T[:, :2]
    np.testing.assert_allclose(uv_transform(uv, (2.0, 3.0), (0.25, -0.5), rotation), expected)


def test_lights_give_directions_and_irradiance():
    position = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    point = Light((0.0, 0.0, 2.0), "point", (1.0, 0.5, 0.25), intensity=8.0)
    np.testing.assert_allclose(point.direction(position)[0], [0, 0, 1])
    np.testing.assert_allclose(point.direction(position)[1], np.array([-1, 0, 2]) / 5 ** 0.5)
    np.testing.assert_allclose(point.irradiance(position), [[2, 1, 0.5], [1.6, 0.8, 0.4]])
    sun = Light((0.0, 3.0, 4.0), color=(1.0, 1.0, 1.0), intensity=2.0)
    np.testing.assert_allclose(sun.direction(position), [[0, 0.6, 0.8]] * 2)
    np.testing.assert_allclose(sun.irradiance(position), np.full((2, 3), 2.0))
    assert point.vector == (0.0, 0.0, 2.0, 1.0) and sun.vector[3] == 0.0


@pytest.mark.parametrize(("arguments", "message"), [
    ({"position": (0, 0, 1), "kind": "spot"}, "unknown light kind 'spot'"),
    ({"position": (0, 0, 0)}, "non-zero direction"),
    ({"position": (0, 0, 1), "intensity": float("nan")}, "must be finite")])
def test_bad_lights_are_refused(arguments, message):
    with pytest.raises(BtfclError, match=message):
        Light(**arguments)


HARNESS = """
uniform sampler2D inputs;     // row i: the inputs of case i, 8 RGBA texels
uniform int mode;
out vec4 result;
vec4 at(int k) { return texelFetch(inputs, ivec2(k, int(gl_FragCoord.x)), 0); }
void main() {
    vec4 scale_rotation = at(2), uv_offset = at(3), light = at(5), intensity = at(6);
    mat3 frame = btf_local_frame(at(0).xyz, at(1), scale_rotation.xy, scale_rotation.z);
    vec3 position = at(7).xyz;
    vec3 values[7] = vec3[7](
        frame[0], frame[1], frame[2], btf_to_local(frame, at(4).xyz),
        vec3(btf_uv_transform(uv_offset.xy, scale_rotation.xy, uv_offset.zw,
                              scale_rotation.z), 0.0),
        btf_light_direction(light, position),
        btf_light_irradiance(light, intensity.rgb, position));
    result = vec4(values[mode], 1.0);
}
"""


def harness_source(target: str) -> str:
    code = "".join((glsl_dir() / name).read_text() for name in ("btf_frame.glsl",
                                                                "btf_lights.glsl"))
    main = HARNESS
    if target == "vk450":
        main = (main.replace("uniform sampler2D inputs;",
                             "layout(set = 0, binding = 1) uniform sampler2D inputs;")
                .replace("uniform int mode;",
                         "layout(set = 0, binding = 0) uniform Mode { int mode; };")
                .replace("out vec4 result;", "layout(location = 0) out vec4 result;"))
    precision = "precision highp sampler2D;\n" if target == "es300" else ""
    return TARGETS[target] + precision + code + main


@pytest.mark.parametrize("target", list(TARGETS))
def test_helpers_compile_for_every_target(tmp_path, target):
    check_compiles(harness_source(target), target, tmp_path)


def test_glsl_helpers_equal_their_references(rng):
    ctx = context()
    n = 64
    normal = rng.normal(size=(n, 3))
    tangent = np.c_[rng.normal(size=(n, 3)), rng.choice([-1.0, 1.0], n)]
    scale = rng.choice([-1, 1], (n, 2)) * rng.uniform(0.3, 4, (n, 2))
    rotation = rng.uniform(-4, 4, n)
    uv, offset = rng.uniform(-2, 2, (n, 2)), rng.uniform(-1, 1, (n, 2))
    w = rng.normal(size=(n, 3))
    lights = [Light(tuple(rng.normal(size=3) * 3), kind) for kind in ("point", "directional")]
    light = np.array([lights[i % 2].vector for i in range(n)])
    intensity = rng.uniform(0, 5, (n, 3))
    position = rng.normal(size=(n, 3))
    rows = np.zeros((n, 8, 4), np.float32)
    rows[:, 0, :3], rows[:, 1], rows[:, 4, :3], rows[:, 5] = normal, tangent, w, light
    rows[:, 2, :2], rows[:, 2, 2], rows[:, 3] = scale, rotation, np.c_[uv, offset]
    rows[:, 6, :3], rows[:, 7, :3] = intensity, position
    data = rows.astype(np.float64)      # the references see the inputs the GPU sees
    frames = np.stack([local_frame(data[i, 0, :3], data[i, 1], data[i, 2, :2], data[i, 2, 2])
                       for i in range(n)])
    point = data[:, 5, 3:4] == 1.0
    to_light = np.where(point, data[:, 5, :3] - data[:, 7, :3], data[:, 5, :3])
    expected = [frames[..., 0], frames[..., 1], frames[..., 2],
                to_local(frames, data[:, 4, :3]),
                np.c_[np.stack([uv_transform(data[i, 3, :2], data[i, 2, :2], data[i, 3, 2:],
                                             data[i, 2, 2]) for i in range(n)]), np.zeros(n)],
                to_light / np.linalg.norm(to_light, axis=-1, keepdims=True),
                np.where(point, data[:, 6, :3] / np.sum(to_light ** 2, -1, keepdims=True),
                         data[:, 6, :3])]
    program = ctx.program(vertex_shader="#version 330 core\nin vec2 position;\nvoid main() "
                          "{ gl_Position = vec4(position, 0.0, 1.0); }\n",
                          fragment_shader=harness_source("330"))
    texture = ctx.texture((8, n), 4, rows.tobytes(), dtype="f4")
    texture.use(0)
    program["inputs"].value = 0
    quad = ctx.buffer(np.array([-1, -1, 1, -1, -1, 1, 1, 1], "f4").tobytes())
    vao = ctx.vertex_array(program, [(quad, "2f", "position")])
    target = ctx.texture((n, 1), 4, dtype="f4")
    framebuffer = ctx.framebuffer(color_attachments=[target])
    framebuffer.use()
    for mode, want in enumerate(expected):
        program["mode"].value = mode
        vao.render(mode=ctx.TRIANGLE_STRIP)
        got = np.frombuffer(framebuffer.read(components=4, dtype="f4"), "f4").reshape(n, 4)
        bound = 1e-5 * np.maximum(1.0, np.abs(want).max(axis=-1, keepdims=True))
        assert np.all(np.abs(got[:, :3] - want) <= bound), mode
    for resource in (vao, quad, framebuffer, target, texture, program):
        resource.release()
