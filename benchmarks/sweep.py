"""Run time against error: every model over its quality knob on the synthetic materials, the
paper's three tables for them, the Pareto plots, and how fit time and memory grow with the
data."""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.common import fit_flags, run_measured
from btfcl.glsl.host import RuntimeModel, standalone_context
from btfcl.glsl.shader_cost import shader_cost
from btfcl.models import specs
from btfcl.output.model import read_manifest

FRAME = (512, 512)
MODELS = tuple(specs())              # the built-in five, cheapest to render first
# the paper's settings (Tables 1 to 3): 2 lobes, 16 PCA components, LPCA 32 clusters x 8
PAPER_SETTINGS = {"laf": "2 lobes", "slaf": "2 lobes", "rf": "2 lobes", "pca": "16",
                  "lpca": "32 x 8"}
# the paper's Table 2 values per texel and Table 3 frame rates (GeForce FX 5900, 2003)
PAPER_VALUES = {"laf": 14, "slaf": 257, "rf": 894, "pca": 3888, "lpca": 85.9}
PAPER_FPS = {"laf": "100", "slaf": "50", "rf": "25", "pca": "6 (12)", "lpca": "11"}
VIEW = np.array([0.3, 0.2, 0.93])
LIGHT = np.array([-0.4, 0.1, 0.9])


def _settings(quick: bool) -> dict[str, list[tuple[str, dict]]]:
    """Per model the (label, options) of each sweep point."""
    lobes = (2,) if quick else (1, 2, 3)
    components = (16,) if quick else (4, 8, 16, 32)
    grid = ([(32, 8)] if quick
            else [(c, k) for c in (8, 16, 32, 64) for k in (4, 8, 16)])
    by_lobes = [(f"{k} lobe{'s' * (k > 1)}", {"lobes": k}) for k in lobes]
    return {"laf": by_lobes, "slaf": by_lobes, "rf": by_lobes,
            "pca": [(str(k), {"components": k}) for k in components],
            "lpca": [(f"{c} x {k}", {"clusters": c, "components": k}) for c, k in grid]}


@dataclass
class Point:
    """One model setting fitted to one material, with its error, storage and render cost."""

    material: str
    model: str
    setting: str
    fit_s: float
    fit_cpu_s: float
    peak_gib: float
    eps_avg: float
    eps_min: float
    eps_max: float
    rmse: float
    psnr_db: float
    ciede2000: float
    paper_values: float
    paper_bytes: float
    stored_bytes: float              # per texel, as written
    tex: int                         # per fragment, one light
    alu: int
    frame_ms: float                  # FRAME pixels, one light, llvmpipe or the GPU's driver
    cost: dict


def _measure(store: str, material: str, model: str, setting: str, options: dict,
             output: Path, ctx, texels: int) -> Point:
    fit = run_measured(["fit", store, "--model", model, "-o", str(output), "--json",
                        *fit_flags(model, options)])
    summary = json.loads(fit.stdout)
    errors = json.loads(run_measured(["eval", str(output), store, "--json"]).stdout)
    cost = shader_cost(read_manifest(output))
    runtime = RuntimeModel(ctx, output)
    try:
        frame = runtime.frame_seconds(VIEW / np.linalg.norm(VIEW),
                                      LIGHT / np.linalg.norm(LIGHT), FRAME)
    finally:
        runtime.release()
    return Point(material, model, setting, fit.seconds, fit.cpu_seconds, fit.peak_gib,
                 errors["eps_avg"], errors["eps_min"], errors["eps_max"], errors["rmse"],
                 errors["psnr_db"] or math.inf, errors["ciede2000_mean"],
                 summary["paper_values_per_texel"], summary["paper_bytes_per_texel"],
                 summary["stored_bytes"] / texels, cost.tex(), cost.alu(), 1e3 * frame,
                 cost.to_dict())


def sweep(swept: list[str], paper_only: list[str], size: int, quick: bool) -> list[Point]:
    """Fit every sweep point to the ``swept`` materials and the paper's settings to the
    ``paper_only`` ones (each fit and evaluation in its own process)."""
    ctx = standalone_context()
    points = []
    with tempfile.TemporaryDirectory() as scratch:
        for material in swept + paper_only:
            store = str(Path(scratch) / f"{material}.zarr")
            run_measured(["synth", material, "-o", store, "--size", str(size)])
            for model, settings in _settings(quick).items():
                for setting, options in settings:
                    if material in paper_only and setting != PAPER_SETTINGS[model]:
                        continue
                    output = Path(scratch) / f"{material}-{model}-{len(points)}"
                    points.append(_measure(store, material, model, setting, options, output,
                                           ctx, size * size))
    ctx.release()
    return points


def _mean(points: list[Point], field: str) -> float:
    return float(np.mean([getattr(p, field) for p in points]))


def _by_setting(points: list[Point]) -> dict[tuple[str, str], list[Point]]:
    groups: dict[tuple[str, str], list[Point]] = {}
    for p in points:
        groups.setdefault((p.model, p.setting), []).append(p)
    return groups


def _sweep_table(points: list[Point], materials: list[str], size: int) -> list[str]:
    lines = [f"## Run time against error: every model over its quality knob ({size}² texels)",
             "", f"Material: {_over(materials)} (UBO2003 sampling). Each fit is `btfcl fit "
             "--json` in its own process (wall and CPU seconds, peak resident memory), its "
             "error `btfcl eval` against the data (eps, RMSE, PSNR, mean CIEDE2000), its "
             "render cost the shader's operations per fragment for one light "
             "(`btfcl.glsl.shader_cost`) and the time of one "
             f"{FRAME[0]}x{FRAME[1]} frame rendered by the GLSL runtime on the moderngl "
             "headless context.", "",
             "| model | setting | fit s | CPU s | peak GiB | eps avg / min / max | RMSE | "
             "PSNR dB | CIEDE2000 | values/texel (paper) | bytes/texel (paper) | "
             "bytes/texel (stored) | TEX | ALU | frame ms |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (model, setting), group in _by_setting(points).items():
        lines.append(
            f"| {model.upper()} | {setting} | {_mean(group, 'fit_s'):.1f} | "
            f"{_mean(group, 'fit_cpu_s'):.1f} | {_mean(group, 'peak_gib'):.2f} | "
            f"{_mean(group, 'eps_avg'):.4f} / {_mean(group, 'eps_min'):.4f} / "
            f"{_mean(group, 'eps_max'):.4f} | {_mean(group, 'rmse'):.4f} | "
            f"{_mean(group, 'psnr_db'):.1f} | {_mean(group, 'ciede2000'):.2f} | "
            f"{group[0].paper_values:.1f} | {group[0].paper_bytes:.1f} | "
            f"{_mean(group, 'stored_bytes'):.0f} | {group[0].tex} | {group[0].alu} | "
            f"{_mean(group, 'frame_ms'):.1f} |")
    return [*lines, ""]


def _paper_tables(points: list[Point], materials: list[str], size: int) -> list[str]:
    paper = {(p.material, p.model): p for p in points
             if p.setting == PAPER_SETTINGS[p.model]}
    table1 = ["## Table 1: eps per material at the paper's settings", "",
              f"{size}² texels, UBO2003; eps avg / min / max (DESIGN.md's error measure); LAF, "
              "SLAF, RF 2 lobes, PCA 16 components, LPCA 32 clusters x 8 components.", "",
              "| material | " + " | ".join(m.upper() for m in MODELS) + " |",
              "|---|" + "---|" * len(MODELS)]
    for material in materials:
        cells = [f"{paper[material, m].eps_avg:.4f} / {paper[material, m].eps_min:.4f} / "
                 f"{paper[material, m].eps_max:.4f}" for m in MODELS]
        table1.append(f"| {material} | " + " | ".join(cells) + " |")
    first = materials[0]
    table2 = ["", "## Table 2: memory per texel at the paper's settings", "",
              "Values per texel by the paper's rule and bytes at its precisions (8-bit albedos, "
              "16-bit lobes, scales and PCA data), beside the paper's Table 2 and what btfcl "
              f"writes (half or float textures, direction lookup tables included) for {size}² "
              "texels. LPCA's count depends on the texture size; the paper assumed 256².", "",
              "| model | values/texel | paper Table 2 | bytes/texel (paper precisions) | "
              "bytes/texel stored |", "|---|---|---|---|---|"]
    for m in MODELS:
        p = paper[first, m]
        table2.append(f"| {m.upper()} {p.setting} | {p.paper_values:.1f} | {PAPER_VALUES[m]} "
                      f"| {p.paper_bytes:.1f} | {p.stored_bytes:.0f} |")
    table3 = ["", "## Table 3: per-fragment operations and frame time", "",
              "TEX (texture fetches) and ALU (arithmetic, comparison, conversion and built-in "
              "function instructions) per fragment, counted in the optimised SPIR-V of the "
              "GLSL runtime (`btfcl.glsl.shader_cost`: `glslangValidator`, then `spirv-opt -O` "
              "until every loop is unrolled; vector instructions count once, both sides of "
              "every branch count). Each runtime call evaluates one (view, light) pair "
              "independently, so nothing but the texel coordinate is shared between lights. "
              "The counts weigh every instruction alike: the runtime divides its addresses "
              "through float (`btf_quotient`, about 8 ALU where an integer division counts "
              "1), which SIMD CPU renderers run at vector speed where they divide integers "
              f"one lane at a time. Frame: one {FRAME[0]}x{FRAME[1]} frame, one light, rendered "
              "by moderngl headless (the OpenGL driver named above), mean of "
              "20 frames.", "",
              "| model | fixed TEX | fixed ALU | per light TEX | per light ALU | frame ms | "
              "paper fps (2003 GPU) |", "|---|---|---|---|---|---|---|"]
    for m in MODELS:
        p = paper[first, m]
        frame = np.mean([paper[x, m].frame_ms for x in materials])
        table3.append(f"| {m.upper()} {p.setting} | {p.cost['fixed_tex']} | "
                      f"{p.cost['fixed_alu']} | {p.cost['per_light_tex']} | "
                      f"{p.cost['per_light_alu']} | {frame:.1f} | {PAPER_FPS[m]} |")
    return [*table1, *table2, *table3, ""]


def _pareto(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the points no other point beats in both x and y, by increasing x."""
    order = np.lexsort((y, x))
    front, best = [], math.inf
    for i in order:
        if y[i] < best:
            front.append(i)
            best = y[i]
    return np.array(front)


def _over(materials: list[str]) -> str:
    """What a point's eps stands for: one material, or the mean over several."""
    return materials[0] if len(materials) == 1 else f"mean over {', '.join(materials)}"


def _plots(points: list[Point], materials: list[str], pages: Path, stem: str) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = _by_setting(points)
    eps = np.array([_mean(g, "eps_avg") for g in groups.values()])
    models = [model for model, _ in groups]
    axes_of = {"fit time (s)": "fit_s", "stored bytes per texel": "stored_bytes",
               f"frame time, {FRAME[0]}x{FRAME[1]} (ms)": "frame_ms"}
    figure, axes = plt.subplots(1, 3, figsize=(15, 4.6), sharey=True)
    colours = dict(zip(MODELS, plt.rcParams["axes.prop_cycle"].by_key()["color"], strict=False))
    for axis, (label, field) in zip(axes, axes_of.items(), strict=True):
        x = np.array([_mean(g, field) for g in groups.values()])
        for model in MODELS:
            chosen = [i for i, m in enumerate(models) if m == model]
            axis.scatter(x[chosen], eps[chosen], color=colours[model], label=model.upper())
        for i, (_, setting) in enumerate(groups):
            axis.annotate(setting, (x[i], eps[i]), fontsize=6, xytext=(3, 2),
                          textcoords="offset points")
        front = _pareto(x, eps)
        axis.plot(x[front], eps[front], color="0.5", linewidth=1, zorder=0,
                  label="Pareto front")
        axis.set_xscale("log")
        axis.set_yscale("log")
        axis.set_xlabel(label)
        axis.grid(True, which="both", linewidth=0.3)
    axes[0].set_ylabel(f"eps ({_over(materials)})")
    axes[0].legend(fontsize=8)
    figure.tight_layout()
    (pages / "images").mkdir(parents=True, exist_ok=True)
    path = pages / "images" / f"{stem}.png"
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return ["Pareto fronts: eps against fit time, stored bytes per texel and frame time, one "
            f"point per model setting (eps of {_over(materials)}); the grey line joins the "
            "settings no other setting beats on both axes.", "",
            f"![eps against fit time, bytes per texel and frame time](images/{path.name})",
            ""]


def _size_sweep(sizes: list[int], wide_sizes: list[int]) -> list[str]:
    lines = ["## Growth with the data", "",
             "Stone, fitted with `btfcl fit` (LAF 2 lobes, PCA 16, LPCA 32 x 8) in its own "
             "process, at growing texel counts with UBO2003 sampling (81 x 81 directions) and, "
             "for LAF and PCA, UBO2014 sampling (151 x 151). The 256² fits are in the tables "
             "above.", "",
             "| sampling | texels | model | fit s | peak GiB |", "|---|---|---|---|---|"]
    options = {"laf": {"lobes": 2}, "pca": {"components": 16},
               "lpca": {"clusters": 32, "components": 8}}
    growth: dict[str, list[tuple[int, float]]] = {m: [] for m in options}
    with tempfile.TemporaryDirectory() as scratch:
        for directions, chosen in (("ubo2003", sizes), ("ubo2014", wide_sizes)):
            for size in chosen:
                store = str(Path(scratch) / f"stone-{directions}-{size}.zarr")
                run_measured(["synth", "stone", "-o", store, "--size", str(size),
                              "--directions", directions])
                for model, extra in options.items():
                    if directions == "ubo2014" and model == "lpca":
                        continue
                    fit = run_measured(["fit", store, "--model", model, "-o",
                                        str(Path(scratch) / f"{model}-{directions}-{size}"),
                                        *fit_flags(model, extra)])
                    lines.append(f"| {directions} | {size}² | {model.upper()} | "
                                 f"{fit.seconds:.1f} | {fit.peak_gib:.2f} |")
                    if directions == "ubo2003":
                        growth[model].append((size * size, fit.seconds))
    lines.append("")
    for model, samples in growth.items():
        texels, seconds = np.log(np.array(samples, dtype=float)).T
        slope = np.polyfit(texels, seconds, 1)[0] if len(samples) > 1 else math.nan
        lines.append(f"- {model.upper()}: fit time grows as texels^{slope:.2f} from "
                     f"{sizes[0]}² to {sizes[-1]}² (least-squares slope of log time against "
                     "log texels; fixed costs such as building the OpenCL programs flatten "
                     "it at small sizes).")
    return [*lines, ""]


def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines (for a page in the folder ``pages``, whose ``images/`` receives the
    plots) of the run-time-against-error benchmarks."""
    swept = ["stone"]
    paper_only = [] if quick else ["fabric", "metal", "leather"]
    size = 16 if quick else 64
    points = sweep(swept, paper_only, size, quick)
    in_sweep = [p for p in points if p.material in swept]
    return [*_sweep_table(in_sweep, swept, size), *_plots(in_sweep, swept, pages, "pareto"),
            *_paper_tables(points, swept + paper_only, size),
            *_size_sweep([8, 16] if quick else [32, 64, 128], [8] if quick else [32, 64])]
