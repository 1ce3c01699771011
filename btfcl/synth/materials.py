"""Procedural materials for the synthetic BTF renderer.

Each material is a periodic height field over the unit texture square with spatially varying
BRDF parameters (diffuse albedo, specular F0, GGX roughness). The maps are built here on a
regular grid, in NumPy, from a seed; ``btfcl.synth.render`` renders them on OpenCL.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from btfcl.core.errors import BtfclError

MAP_RESOLUTION = 256


@dataclass(frozen=True)
class MaterialMaps:
    """Grids over the unit texture square; row index follows v, column index follows u.

    Attributes
    ----------
    height : ndarray of shape (G, G)
        Height above the base plane in units of the texture period, in [0, relief].
    diffuse : ndarray of shape (G, G, 3)
        Diffuse albedo, linear RGB.
    specular : ndarray of shape (G, G, 3)
        Specular reflectance at normal incidence (Schlick F0), linear RGB.
    roughness : ndarray of shape (G, G)
        GGX alpha.
    relief : float
        Maximum height.
    ambient : float
        Fraction of the diffuse albedo lit regardless of shadowing (stands for
        inter-reflections).
    """

    height: np.ndarray
    diffuse: np.ndarray
    specular: np.ndarray
    roughness: np.ndarray
    relief: float
    ambient: float

    @property
    def resolution(self) -> int:
        return self.height.shape[0]


def _grid(g: int) -> tuple[np.ndarray, np.ndarray]:
    centres = (np.arange(g) + 0.5) / g
    u, v = np.meshgrid(centres, centres)
    return u, v


def _normalise(x: np.ndarray) -> np.ndarray:
    return (x - x.min()) / max(float(np.ptp(x)), 1e-12)


def _noise(rng: np.random.Generator, g: int, slope: float, low: int = 1,
           high: float | None = None, stretch: tuple[float, float] = (1.0, 1.0)) -> np.ndarray:
    """Periodic noise in [0, 1]: white noise with a power-law spectrum |k|^-slope."""
    white = rng.normal(size=(g, g))
    ky = np.fft.fftfreq(g, 1.0 / g)[:, None] * stretch[1]
    kx = np.fft.fftfreq(g, 1.0 / g)[None, :] * stretch[0]
    k = np.hypot(kx, ky)
    band = (k >= low) & (k <= (high or g / 2))
    spectrum = np.where(band, np.maximum(k, 1e-9) ** -slope, 0.0)
    return _normalise(np.real(np.fft.ifft2(np.fft.fft2(white) * spectrum)))


def _cells(rng: np.random.Generator, g: int, count: int) -> tuple[np.ndarray, ...]:
    """Periodic Worley distances F1, F2 and the nearest cell's index, each of shape (G, G)."""
    sites = rng.random((count, 2))
    u, v = _grid(g)
    d = np.empty((count, g, g))
    for i, (su, sv) in enumerate(sites):
        du = np.abs(u - su)
        dv = np.abs(v - sv)
        d[i] = np.hypot(np.minimum(du, 1 - du), np.minimum(dv, 1 - dv))
    order = np.argsort(d, axis=0)
    f1 = np.take_along_axis(d, order[:1], axis=0)[0]
    f2 = np.take_along_axis(d, order[1:2], axis=0)[0]
    return f1, f2, order[0]


def _smoothstep(edge0: float, edge1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _fabric(rng: np.random.Generator, g: int) -> MaterialMaps:
    """Plain weave of red warp and cream weft threads: soft, rough, moderately deep."""
    threads = 8
    u, v = _grid(g)
    fu, fv = np.modf(u * threads)[0], np.modf(v * threads)[0]
    i, j = np.floor(u * threads), np.floor(v * threads)
    across_warp = np.sqrt(np.clip(1 - (2 * fu - 1) ** 2, 0, 1))
    across_weft = np.sqrt(np.clip(1 - (2 * fv - 1) ** 2, 0, 1))
    # over-under: the warp rises where (i + j) is even, the weft where it is odd
    warp = across_warp * (0.72 + 0.28 * np.cos(np.pi * (v * threads - 0.5 + i)))
    weft = across_weft * (0.72 - 0.28 * np.cos(np.pi * (u * threads - 0.5 + j)))
    fuzz = _noise(rng, g, 1.0, low=24)
    height = _normalise(np.maximum(warp, weft) + 0.08 * fuzz)
    on_warp = warp >= weft
    tint = 0.85 + 0.3 * _noise(rng, g, 1.5, low=2)[..., None]
    diffuse = np.where(on_warp[..., None], [0.55, 0.07, 0.06], [0.62, 0.56, 0.42]) * tint
    specular = np.full((g, g, 3), 0.04)
    roughness = 0.65 + 0.15 * fuzz
    return MaterialMaps(height * 0.03, diffuse, specular, roughness, 0.03, 0.05)


def _stone(rng: np.random.Generator, g: int) -> MaterialMaps:
    """Cobbles separated by deep grooves: strong self-shadowing and occlusion."""
    f1, f2, cell = _cells(rng, g, 14)
    rough = _noise(rng, g, 1.2, low=3)
    plateau = _smoothstep(0.0, 0.06, f2 - f1)
    height = _normalise(plateau * (0.75 + 0.25 * rough) + 0.05 * _noise(rng, g, 0.8, low=40))
    shade = rng.uniform(0.6, 1.0, 14)[cell][..., None]
    base = np.array([0.42, 0.38, 0.33]) * shade * (0.75 + 0.35 * rough[..., None])
    dirt = np.array([0.12, 0.1, 0.08])
    diffuse = dirt + (base - dirt) * plateau[..., None]
    specular = np.full((g, g, 3), 0.04)
    roughness = 0.75 + 0.15 * rough
    return MaterialMaps(height * 0.08, diffuse, specular, roughness, 0.08, 0.04)


def _metal(rng: np.random.Generator, g: int) -> MaterialMaps:
    """Brushed gold with a few hammer dents: shallow relief, narrow coloured highlights."""
    brushed = _noise(rng, g, 1.0, low=8, stretch=(12.0, 1.0))
    f1, _, _ = _cells(rng, g, 6)
    dents = 1 - _smoothstep(0.0, 0.12, f1)
    height = _normalise(0.6 * brushed - 0.8 * dents)
    diffuse = np.full((g, g, 3), 0.02)
    specular = np.array([1.0, 0.77, 0.34]) * (0.92 + 0.08 * brushed[..., None])
    roughness = 0.16 + 0.08 * _noise(rng, g, 1.5, low=2)
    return MaterialMaps(height * 0.006, diffuse, specular, roughness, 0.006, 0.02)


def _leather(rng: np.random.Generator, g: int) -> MaterialMaps:
    """Dark brown grain bumps with creases and a glossy finish."""
    f1, f2, _ = _cells(rng, g, 90)
    grain = _smoothstep(0.0, 0.03, f2 - f1) * (1 - 0.5 * _smoothstep(0.0, 0.07, f1))
    fine = _noise(rng, g, 1.0, low=30)
    height = _normalise(grain + 0.15 * fine)
    tone = 0.8 + 0.4 * _noise(rng, g, 1.5, low=2)[..., None]
    diffuse = np.array([0.2, 0.1, 0.055]) * tone * (0.7 + 0.3 * height[..., None])
    specular = np.full((g, g, 3), 0.05)
    roughness = 0.22 + 0.12 * (1 - height)
    return MaterialMaps(height * 0.02, diffuse, specular, roughness, 0.02, 0.04)


MATERIALS = {
    "fabric": (_fabric, "plain-weave fabric: diffuse, rough, threads casting soft shadows"),
    "stone": (_stone, "cobbled stone: deep grooves, strong shadows and occlusion"),
    "metal": (_metal, "brushed gold: shallow dents, near-specular coloured highlights"),
    "leather": (_leather, "glossy leather: grain bumps and creases, medium highlights"),
}


def material_names() -> list[str]:
    return list(MATERIALS)


def material_maps(name: str, seed: int = 0, resolution: int = MAP_RESOLUTION) -> MaterialMaps:
    """The maps of a named material; the same name, seed and resolution give the same maps."""
    try:
        build, _ = MATERIALS[name]
    except KeyError:
        raise BtfclError(
            f"unknown material {name!r}; choose one of {', '.join(MATERIALS)}"
        ) from None
    if resolution < 8:
        raise BtfclError(f"map resolution must be at least 8, got {resolution}")
    return build(np.random.default_rng([seed, list(MATERIALS).index(name)]), resolution)
