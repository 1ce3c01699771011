"""NumPy float64 reference of ``kernels/synth.cl``, for a few texels at a time.

It follows the kernel step by step (same march lengths, bisections, normals, BRDF and
visibility interpolation), so the tests can compare the two on any texel and direction.
"""

from __future__ import annotations

import numpy as np

from btfcl.core.directions import DirectionSet
from btfcl.synth.materials import MaterialMaps
from btfcl.synth.render import BISECTIONS, MAX_STEPS, PENUMBRA, TRACE_STEP, packed_params


def _bilinear(uv: np.ndarray, g: int) -> tuple[np.ndarray, ...]:
    """Wrapped neighbour indices (i0, i1, j0, j1) and weights (fu, fv) for uv (..., 2)."""
    uv = uv - np.floor(uv)
    x, y = uv[..., 0] * g - 0.5, uv[..., 1] * g - 0.5
    fx, fy = np.floor(x), np.floor(y)
    i0, j0 = fx.astype(np.int64) % g, fy.astype(np.int64) % g
    return i0, (i0 + 1) % g, j0, (j0 + 1) % g, x - fx, y - fy


def grid_sample(grid: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Periodic bilinear sample of a (G, G) or (G, G, C) grid at uv (..., 2)."""
    i0, i1, j0, j1, fu, fv = _bilinear(uv, grid.shape[0])
    if grid.ndim == 3:
        fu, fv = fu[..., None], fv[..., None]
    top = grid[j0, i0] * (1 - fu) + grid[j0, i1] * fu
    bottom = grid[j1, i0] * (1 - fu) + grid[j1, i1] * fu
    return top * (1 - fv) + bottom * fv


def grid_normal(height: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Unit normals (..., 3) of the height field from central differences one cell apart."""
    e = 1.0 / height.shape[0]
    du, dv = np.array([e, 0.0]), np.array([0.0, e])
    dhdu = (grid_sample(height, uv + du) - grid_sample(height, uv - du)) / (2 * e)
    dhdv = (grid_sample(height, uv + dv) - grid_sample(height, uv - dv)) / (2 * e)
    n = np.stack([-dhdu, -dhdv, np.ones_like(dhdu)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def _steps(reach: float, g: int) -> int:
    return int(np.clip(np.ceil(reach * g / TRACE_STEP), 1, MAX_STEPS))


def first_hit(height: np.ndarray, base: np.ndarray, direction: np.ndarray,
              relief: float) -> np.ndarray:
    """Where rays from ``direction`` towards base points (n, 2) first meet the surface."""
    sin_theta = np.hypot(direction[0], direction[1])
    if sin_theta < 1e-6:
        return base.copy()
    heading = direction[:2] / sin_theta
    cot_theta = direction[2] / sin_theta
    reach = relief / cot_theta
    steps = _steps(reach, height.shape[0])
    step = reach / steps
    above = np.full(len(base), reach)
    below = np.zeros(len(base))
    found = np.zeros(len(base), dtype=bool)
    for k in range(1, steps + 1):
        d = reach - k * step
        hit = ~found & (d * cot_theta <= grid_sample(height, base + d * heading))
        below[hit], above[hit] = d, d + step
        found |= hit
    for _ in range(BISECTIONS):
        d = 0.5 * (above + below)
        under = d * cot_theta <= grid_sample(height, base + d[:, None] * heading)
        below = np.where(under, d, below)
        above = np.where(under, above, d)
    return base + below[:, None] * heading


def visibility(height: np.ndarray, cells: np.ndarray, direction: np.ndarray,
               relief: float) -> np.ndarray:
    """Soft visibility of ``direction`` at grid samples with flat indices ``cells`` (m,)."""
    g = height.shape[0]
    sin_theta = np.hypot(direction[0], direction[1])
    if sin_theta <= 1e-6:
        return np.ones(len(cells))
    start = np.stack([(cells % g + 0.5) / g, (cells // g + 0.5) / g], axis=1)
    h0 = height.reshape(-1)[cells]
    heading = direction[:2] / sin_theta
    cot_theta = direction[2] / sin_theta
    reach = (relief - h0) / cot_theta
    lit = np.ones(len(cells))
    for c in range(len(cells)):
        if reach[c] <= 0:          # at the relief's top nothing lies above: fully lit
            continue
        steps = _steps(reach[c], g)
        d = np.arange(1, steps + 1) * (reach[c] / steps)
        along = start[c] + d[:, None] * heading
        clearance = h0[c] + d * cot_theta - grid_sample(height, along)
        lit[c] = min(1.0, float(np.min(PENUMBRA * clearance / d)))
    return np.clip(lit, 0.0, 1.0)


def brdf_cos(n, v, light, rho_d, f0, alpha):
    """pi f(v, l) (n . l) of Lambert + GGX, as in ``btfcl_brdf.h``; arrays broadcast."""
    facing = (np.sum(n * light, axis=-1) > 0).astype(float)
    nl = np.maximum(np.sum(n * light, axis=-1), 1e-4)
    nv = np.maximum(np.sum(n * v, axis=-1), 1e-4)
    h = (v + light) / np.linalg.norm(v + light, axis=-1, keepdims=True)
    nh = np.maximum(np.sum(n * h, axis=-1), 0.0)
    a2 = alpha**2
    d = nh**2 * (a2 - 1) + 1
    ndf = a2 / (np.pi * d * d)
    vis = 0.5 / (nl * np.sqrt(nv**2 * (1 - a2) + a2) + nv * np.sqrt(nl**2 * (1 - a2) + a2))
    c = 1.0 - np.maximum(np.sum(v * h, axis=-1), 0.0)
    fresnel = f0 + (1 - f0) * (c**5)[..., None]
    return facing[..., None] * (rho_d + np.pi * (ndf * vis)[..., None] * fresnel) * nl[..., None]


def render_texels(maps: MaterialMaps, size: int, views: DirectionSet, lights: DirectionSet,
                  rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Reference values of texels (rows[i], cols[i]), array of shape (V, L, n, 3)."""
    height, relief, g = maps.height, maps.relief, maps.resolution
    params = packed_params(maps).astype(np.float64)
    base = np.stack([(cols + 0.5) / size, 1.0 - (rows + 0.5) / size], axis=1)
    out = np.empty((len(views), len(lights), len(rows), 3))
    for v, view in enumerate(views.vectors):
        hits = first_hit(height, base, view, relief)
        n = grid_normal(height, hits)
        p = grid_sample(params, hits)
        i0, i1, j0, j1, fu, fv = _bilinear(hits, g)
        corners = np.stack([j0 * g + i0, j0 * g + i1, j1 * g + i0, j1 * g + i1], axis=1)
        weights = np.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv], axis=1)
        for li, light in enumerate(lights.vectors):
            lit = visibility(height, corners.ravel(), light, relief).reshape(corners.shape)
            lit = np.sum(lit * weights, axis=1)
            shaded = brdf_cos(n, view, light, p[:, 0:3], p[:, 3:6], p[:, 6])
            out[v, li] = lit[:, None] * shaded + maps.ambient * p[:, 0:3] * max(light[2], 0.0)
    return out
