"""How close the LAF search gets to the best its model allows, per number of starts: for
random texels of each material, the share whose luminance fit ends within 1e-3 (relative)
of the best cost known for them (the best of 32 diverse starts run to convergence by the
float64 reference, and of every setting), beside the fit's time."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmarks.common import timed
from btfcl.compute import lm_reference
from btfcl.compute.device import get_device
from btfcl.compute.lm import LmOptions
from btfcl.models.fitter import planar_tile
from btfcl.models.laf import LafSolver
from btfcl.models.lobe_fit import luminance, normalisation, pair_geometry, starting_lobes
from btfcl.models.lobe_reference import LafLuminance
from btfcl.models.lobes import EXPONENT_MAX
from btfcl.synth.render import synthesize

SETTINGS = (1, 2, 3, 4, 8, 16, 32)     # --starts
QUICK_SETTINGS = (1, 3, 8)
DEFAULT = 3
REFERENCE_STARTS = 32
LOBES = 2
WITHIN = 1e-3


def diverse_starts(y: np.ndarray, geometry: np.ndarray, count: int,
                   rng: np.random.Generator) -> list[np.ndarray]:
    """``count`` starts (n, 4 K) for luminance y (S, n): btfcl's four seed rotations, then
    lobes of random direction (above the surface) and exponent (1 to 300, log-uniform), each
    with amplitude peak / K at its peak."""
    starts = [starting_lobes(y, geometry, LOBES, j) for j in range(4)]
    ratio = y / geometry[:, 3:4]
    peak = np.maximum(ratio.max(0) - np.median(ratio, axis=0), 1e-6)
    n = y.shape[1]
    while len(starts) < count:
        theta = np.empty((n, 4 * LOBES))
        for k in range(LOBES):
            direction = np.column_stack([rng.uniform(-1, 1, (n, 2)), rng.uniform(0.2, 1, n)])
            exponent = np.exp(rng.uniform(0.0, np.log(300.0), n))
            size = (peak / LOBES) ** (1.0 / exponent)
            theta[:, 4 * k:4 * k + 3] = size[:, None] * direction
            theta[:, 4 * k + 3] = np.log(exponent / (EXPONENT_MAX - exponent))
        starts.append(theta)
    return starts


def reference_costs(y: np.ndarray, geometry: np.ndarray,
                    rng: np.random.Generator) -> np.ndarray:
    """Per texel (column of luminance y (S, m)) the lowest cost of REFERENCE_STARTS diverse
    starts (:func:`diverse_starts`), each run to convergence (at most 200 iterations) by
    the float64 reference: (m,), inf where none stays finite."""
    model = LafLuminance(geometry, np.zeros(y.shape[1]))
    reference = np.full(y.shape[1], np.inf)
    for start in diverse_starts(y, geometry, REFERENCE_STARTS, rng):
        found = lm_reference.solve(model, y.T, start, len(geometry),
                                   LmOptions(max_iterations=200))
        reference = np.fmin(reference, np.where(np.isfinite(found.cost), found.cost, np.inf))
    return reference


def _material(name: str, size: int, sample: int, rng: np.random.Generator,
              settings: tuple[int, ...]) -> list[str]:
    btf = synthesize(name, size)
    planar = planar_tile(btf.to_array(), 16)
    device = get_device()
    results, seconds = {}, {}
    for starts in settings:
        solver = LafSolver(btf.views, btf.lights, LOBES, starts, LmOptions(), device)
        solver(planar[..., :16])                               # programs built, warm
        results[starts], seconds[starts] = timed(solver, planar)
    geometry = pair_geometry(btf.views, btf.lights)
    y = luminance(planar).reshape(len(btf.views) * len(btf.lights), -1)
    y = (y / normalisation(y, geometry))[:, : size * size]
    chosen = rng.choice(size * size, sample, replace=False)
    reference = reference_costs(y[:, chosen], geometry, rng)
    ours = {s: r.lm.cost[chosen] for s, r in results.items()}
    best = np.fmin.reduce([reference, *ours.values()])
    lines = []
    for starts in settings:
        share = np.mean(ours[starts] <= best * (1 + WITHIN))
        eps = results[starts].view_errors["float"][0].sum(0)[: size * size] / len(geometry)
        lines.append(f"| {name} | {starts}{' (default)' if starts == DEFAULT else ''} | "
                     f"{seconds[starts]:.2f} | {seconds[starts] / seconds[DEFAULT]:.2f} | "
                     f"{100 * share:.1f}% | {eps.mean():.5f} |")
    lines.append(f"| {name} | float64 reference, {REFERENCE_STARTS} starts | | | "
                 f"{100 * np.mean(reference <= best * (1 + WITHIN)):.1f}% | |")
    return lines


def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines of the search table."""
    materials = ["stone"] if quick else ["fabric", "stone", "metal", "leather"]
    size, sample = (16, 8) if quick else (32, 48)
    rng = np.random.default_rng(0)
    lines = [f"## The LAF search against the best-known cost ({size}² texels, {LOBES} lobes)",
             "", f"Per material, {sample} random texels: the share whose LAF luminance fit "
             f"ends within {WITHIN:g} (relative) of the best cost known for the texel, the "
             f"lowest of {REFERENCE_STARTS} diverse starts (btfcl's four seed rotations and "
             "random lobes) each run to convergence by the float64 reference "
             "(`btfcl.compute.lm_reference`, at most 200 iterations) and of every setting "
             "below; the fit's seconds (`LafSolver` on the whole tile, both cores: the K - 1 "
             "lobe fit it nests on, the starts, the colours) and eps (float). Setting: "
             "`btfcl fit --starts N` (`benchmarks/lobe_search.py`).", "",
             "| material | starts | fit s | x default | within 1e-3 of the best | eps |",
             "|---|---|---|---|---|---|"]
    for name in materials:
        lines += _material(name, size, sample, rng, QUICK_SETTINGS if quick else SETTINGS)
    return [*lines, ""]
