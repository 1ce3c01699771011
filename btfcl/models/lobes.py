"""The Lafortune lobes that LAF, SLAF and RF share: their parameters, their values, their
options and the reference decoder.

A lobe is s(w) = max(Cx wx + Cy wy + Cz wz, 0)^n on a weight vector w: w = v * l
(componentwise) for LAF and SLAF, w = l for RF's per-view lobes. Fits vary
u = log(n / (EXPONENT_MAX - n)) instead of n (``kernels/btfcl_lobes.h``), which keeps the
exponent in (0, EXPONENT_MAX).

Every lobe model is evaluated in a per-view form: for measured view v the value at light l
is lz (D_v + A_v S_v(l)) with S_v(l) = sum_k max(a_k lx + b_k ly + c_k lz, 0)^n_k. LAF has
D_v = rho_d, A_v = rho_s and (a, b, c) = (Cx vx, Cy vy, Cz vz); SLAF scales both by T_v; RF
stores its own A_v and lobes per view.

The lobes take a query direction beyond the measured elevation (the largest theta of the
views and lights, in whole degrees up: BTF_MEASURED_THETA) at that elevation, the same
azimuth (:func:`within_measured`), the cosine lz staying the query's: beyond it the data
never constrained them, and a lobe of coefficients above 1 grows as (C . l)^n, past
float32's range for n near EXPONENT_MAX.
"""

from __future__ import annotations

import math
from abc import abstractmethod

import numpy as np

from btfcl.core.directions import unit_direction
from btfcl.core.interpolation import lookup_weights
from btfcl.models.decoder import FittedModel
from btfcl.models.spec import SIZE, GlslSide, Macro, ModelSpec, Option, Texture, parameter

EXPONENT_MAX = 1000.0      # lobe exponents lie in (0, EXPONENT_MAX)
C_MAX = 10.0               # steps keep |C_j| <= C_MAX (on luminance normalised to max 1)
MAX_LOBES = 4
LOBE_OPTIONS = (
    Option("lobes", int, 2, "Lafortune lobes", low=1, high=MAX_LOBES),
    Option("starts", int, 3, "starting lobe sets per texel, the best kept", low=1),
    Option("iterations", int, 50, "most Levenberg-Marquardt iterations per problem", low=1),
)
# the GLSL arguments after a lobe model's samplers (btf_laf.glsl, btf_slaf.glsl, btf_rf.glsl)
LOBE_SCALARS = (SIZE, parameter("lobe_count", "lobes", bound_macro="BTF_MAX_LOBES"))


def measured_theta(manifest: dict) -> int:
    """The largest elevation of an output's measured views and lights, whole degrees from
    the normal, rounded up; of a scene's material, that of its source's (the provenance's
    ``scene.measured_theta_deg``): the scene restricts the directions it uses (a view cone,
    fixed lights), not those its source measured, so its materials of one source share one
    elevation."""
    scene = manifest.get("provenance", {}).get("scene", {})
    theta = scene.get("measured_theta_deg",
                      max(max(manifest[s]["theta_deg"]) for s in ("views", "lights")))
    return math.ceil(theta - 1e-9)


MEASURED_THETA = Macro("BTF_MEASURED_THETA", measured_theta, default=75)
ACROSS_TINY = 1e-6      # below it a direction's azimuth is taken as 0 (btf_measured too)


def within_measured(directions: np.ndarray, theta_deg: float) -> np.ndarray:
    """Unit directions (p, 3) with those beyond ``theta_deg`` from the normal moved to it,
    at the same azimuth (azimuth 0 for one within ACROSS_TINY of straight down; btf_measured
    in btf_laf.glsl)."""
    directions = np.asarray(directions, dtype=np.float64)
    lowest = np.cos(np.radians(theta_deg))
    across = np.hypot(directions[:, 0], directions[:, 1])
    toward = np.where((across > ACROSS_TINY)[:, None],
                      directions[:, :2] / np.maximum(across, ACROSS_TINY)[:, None], [1.0, 0.0])
    moved = np.column_stack([toward * np.sqrt(1 - lowest * lowest),
                             np.full(len(directions), lowest)])
    return np.where((directions[:, 2] < lowest)[:, None], moved, directions)


def lobe_spec(name: str, title: str, fitter: type, decoder: type, storage, snippets: tuple,
              textures: tuple[str, ...], directions: tuple[str, ...],
              trials: tuple[dict, ...], taps: int = 4,
              constant_taps: bool = False) -> ModelSpec:
    """The spec of a lobe model: the lobe options, a label such as ``laf 2 lobes``, and a
    GLSL function ``btf_<name>`` taking ``textures``, the ``directions`` looked up, the
    material's size and the lobe count; ``taps`` and ``constant_taps``: its level filters'
    (GlslSide's)."""
    def label(options: dict) -> str:
        return f"{name} {options['lobes']} lobe{'s' * (options['lobes'] > 1)}"

    return ModelSpec(
        name=name, title=title, fitter=fitter, decoder=decoder, options=LOBE_OPTIONS,
        storage=storage, label=label,
        glsl=GlslSide(function=f"btf_{name}", snippets=snippets,
                      textures=tuple(Texture(t) for t in textures), directions=directions,
                      scalars=LOBE_SCALARS, macros=(MEASURED_THETA,), taps=taps,
                      constant_taps=constant_taps),
        trials=trials, trial_texels=256)


def lobe_defines(lobes: int) -> dict:
    """The build options of the lobe kernels (``btfcl_lobes.h``) for ``lobes`` lobes (the
    ``lobes`` option's range, 1 to MAX_LOBES, is checked with the model's options)."""
    return {"LOBES": lobes, "EXPONENT_MAX": EXPONENT_MAX, "C_MAX": C_MAX}


def exponent(u: np.ndarray) -> np.ndarray:
    """Lobe exponent n from its fitted variable u (kernels/btfcl_lobes.h)."""
    with np.errstate(over="ignore"):
        return EXPONENT_MAX / (1.0 + np.exp(-np.asarray(u, dtype=np.float64)))


def exponent_form(theta: np.ndarray) -> np.ndarray:
    """Parameters (..., 4K) with each lobe's u replaced by its exponent n."""
    out = np.array(theta, dtype=np.float64)
    out[..., 3::4] = exponent(out[..., 3::4])
    return out


def per_view_lobes(lobes: np.ndarray, views: np.ndarray) -> np.ndarray:
    """LAF's lobes on w = v * l as lobes on l in each view: C scaled componentwise by the view
    (a, b, c) = (Cx vx, Cy vy, Cz vz), the exponent (or its variable) kept. ``lobes`` has
    shape (..., 4K) and ``views`` (V, 3) -> (V, ..., 4K), or (3,) -> (..., 4K)."""
    views = np.asarray(views, np.float64)
    count = lobes.shape[-1] // 4
    factors = np.ones((*views.shape[:-1], 4 * count))
    for k in range(count):
        factors[..., 4 * k:4 * k + 3] = views
    if views.ndim == 1:
        return lobes * factors
    return lobes[None] * factors.reshape(len(views), *([1] * (lobes.ndim - 1)), -1)


def lafortune(base: np.ndarray, n: np.ndarray) -> np.ndarray:
    """max(base, 0)^n, 0 where base <= 0 (whatever n)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return np.where(base > 0, np.maximum(base, 0.0) ** n, 0.0)


def lobe_sum(lobes: np.ndarray, light: np.ndarray) -> np.ndarray:
    """S = sum_k max(a_k lx + b_k ly + c_k lz, 0)^n_k for lobes (..., K, 4) in exponent form
    and lights (p, 3): shape (p, ...)."""
    base = lobes[..., :3] @ np.asarray(light).T                  # (..., K, p)
    total = lafortune(base, lobes[..., 3:4]).sum(-2)               # (..., p)
    return np.moveaxis(total, -1, 0)


class LobeDecoder(FittedModel):
    """Reference decoder of the lobe models, through their per-view form.

    Subclasses give, for measured view v, D_v and A_v (h, w, 3) and the lobes on l
    (h, w, K, 4) in exponent form.
    """

    def __init__(self, *args):
        super().__init__(*args)
        self.lobes = int(self.parameters["lobes"])
        self.measured_theta = measured_theta(self.manifest)

    def slot(self, texture: str, slot: int, rows: slice, cols: slice) -> np.ndarray:
        t = self.textures[texture]
        return t.layout.get(t.arrays, slot, rows, cols).astype(np.float64)

    def lobe_slots(self, first: int, rows: slice, cols: slice) -> np.ndarray:
        """Lobes (h, w, K, 4) from slots first .. first + K - 1 of the ``lobes`` texture."""
        return np.stack([self.slot("lobes", first + k, rows, cols)
                         for k in range(self.lobes)], -2)

    @abstractmethod
    def view_terms(self, rows: slice, cols: slice, v: int) -> tuple:
        """(D, A, lobes) of measured view v."""

    def _values(self, terms: tuple, light: np.ndarray, lobe_light: np.ndarray | None = None
                ) -> np.ndarray:
        """The per-view form at lights (p, 3), its lobes at ``lobe_light`` (default the
        lights)."""
        diffuse, albedo, lobes = terms
        s = lobe_sum(lobes, light if lobe_light is None else lobe_light)       # (p, h, w)
        return light[:, 2, None, None, None] * (diffuse + albedo * s[..., None])

    def decode(self, rows: slice, cols: slice, views: np.ndarray, lights: np.ndarray,
               out: np.ndarray | None = None) -> np.ndarray:
        h, w = rows.stop - rows.start, cols.stop - cols.start
        out = np.empty((len(views), h, w, 3)) if out is None else out
        vectors = self.lights.vectors
        for v in np.unique(views):
            pick = np.nonzero(views == v)[0]
            out[pick] = self._values(self.view_terms(rows, cols, int(v)),
                                     vectors[lights[pick]])
        return out

    def render(self, view, light, rows: slice | None = None,
               cols: slice | None = None) -> np.ndarray:
        """BTF(x, v, l) for directions (3,) (made unit): the per-view outputs at the three
        measured views around ``view`` blended with the lookup weights (as the GLSL runtime
        does), each evaluated at ``light`` itself (its lobes within the measured elevation); 0
        for a light at or below the horizon."""
        rows = rows or slice(0, self.height)
        cols = cols or slice(0, self.width)
        view, light = unit_direction(view, "view"), unit_direction(light, "light")
        shape = (rows.stop - rows.start, cols.stop - cols.start, 3)
        if light[2] <= 0:
            return np.zeros(shape)
        ids, weights = lookup_weights(*self.lookup("views"), view[None])
        out = np.zeros(shape)
        lobe_light = within_measured(light[None], self.measured_theta)
        for v, weight in zip(ids[0], weights[0], strict=True):
            if weight > 0:
                out += weight * self._values(self.view_terms(rows, cols, int(v)),
                                             light[None], lobe_light)[0]
        return out
