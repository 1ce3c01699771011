"""Texture memory per texel at the paper's settings (its Table 2, extended): the bytes each
model's output takes on the GPU at 32² and 64² texels for each precision its fit can store
(``kinds``: 8-bit, half, float for PCA and LPCA; rgb9e5, half, float for the lobe
models), at 256² from the same textures laid out at that size, and the eps at each,
against the paper's bytes and the goals (256² within 1.25x of the paper, 64² within 2x)."""

from __future__ import annotations

from pathlib import Path

from benchmarks.common import PAPER_OPTIONS
from btfcl.core.btf import Btf
from btfcl.core.directions import ubo2003
from btfcl.core.errors import BtfclError
from btfcl.models import fit_model, specs
from btfcl.scene.auto import bytes_at
from btfcl.synth.render import synthesize

LARGE = 256                        # the paper's texture size
GOALS = {LARGE: 1.25, 64: 2.0}     # most bytes per texel, as multiples of the paper's


def _row(model: str, options: dict, precision: str, data: dict[int, Btf],
         paper: dict[int, float]) -> tuple[list[str], dict[int, float], float] | str:
    """The table cells (eps and bytes per texel at each size), bytes over the paper's per
    size (``paper``: its bytes per texel at each size), and the bytes per texel at LARGE, of
    one model at one precision; the reason where the fit refuses the precision."""
    cells, ratios = [], {}
    for size, btf in data.items():
        try:
            output = fit_model(model, btf, precision=precision, **options)
        except BtfclError as refused:          # values beyond the half range
            return str(refused)
        per_texel = output.manifest["storage"]["stored_bytes"] / size**2
        cells += [f"{output.manifest['fit']['eps_avg']:.4f}", f"{per_texel:.0f}"]
        ratios[size] = per_texel / paper[size]
    large = bytes_at(output.textures, LARGE, LARGE) / LARGE**2
    ratios[LARGE] = large / paper[LARGE]
    return cells, ratios, large


def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines of the memory table."""
    small, medium = (12, 16) if quick else (32, 64)
    lines = [f"## Texture memory per texel ({small}², {medium}², {LARGE}²; paper settings)", "",
             "Stone, UBO2003, each model at the paper's settings (LAF, SLAF, RF 2 lobes, PCA 16, "
             "LPCA 32 x 8) fitted with `fit_model(..., precision=P)` for each precision P; bytes "
             "per texel are the GPU bytes of every texture of the output (the manifest's "
             "`storage.stored_bytes`, what `btfcl info` lists: atlas padding and the direction "
             "lookups the runtime samples included; RGB as three channels) over the texels. "
             f"{LARGE}²: the {medium}² fit's textures laid out at {LARGE}² texels "
             "(`btfcl.scene.auto.bytes_at`: per-texel images scale, tables and lookups do not); "
             "its eps is not measured here. snorm8: signed normalised 8-bit Eigen-Textures "
             "(PCA) and Eigen-BRDFs (LPCA); rgb9e5: shared-exponent RGB albedos and scales "
             "(4 bytes a texel) with half-float lobe parameters (LAF, SLAF, RF); half: "
             "half-float lobes too; "
             "float: everything float. *x paper*: over the bytes the paper's Table 2 rule "
             "gives at that size (LPCA's cluster tables spread over that size's texels; the "
             "other models' per-texel bytes do not depend on the size); *paper bytes*: at "
             f"{LARGE}², and LPCA's at {medium}² in brackets. Goals: {LARGE}² within "
             f"{GOALS[LARGE]}x, 64² within {GOALS[64]}x.", "",
             f"| model | paper bytes | precision | eps {small}² | bytes {small}² | eps {medium}² "
             f"| bytes {medium}² | x paper | bytes {LARGE}² | x paper |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    best: dict[str, dict[int, float]] = {}
    data = {size: synthesize("stone", size, ubo2003(), seed=0) for size in (small, medium)}
    for model, options in PAPER_OPTIONS.items():
        spec = specs()[model]
        paper = {size: spec.storage(spec.check_options(options), (81, 81, size, size, 3))
                 ["paper_bytes_per_texel"] for size in (small, medium, LARGE)}
        paper_cell = f"{paper[LARGE]:.1f}" + (f" ({paper[medium]:.1f})"
                                              if paper[medium] != paper[LARGE] else "")
        label = model.upper() + spec.label(options)[len(model):]
        for precision in spec.fitter.kinds:
            row = _row(model, options, precision, data, paper)
            if isinstance(row, str):
                lines.append(f"| {label} | {paper_cell} | {precision} | {row} |")
                continue
            cells, ratios, large = row
            for size, ratio in ratios.items():
                fewest = best.setdefault(model, {})
                fewest[size] = min(ratio, fewest.get(size, ratio))
            lines.append(f"| {label} | {paper_cell} | {precision} | {' | '.join(cells)} | "
                         f"{ratios[medium]:.2f} | {large:.0f} | {ratios[LARGE]:.2f} |")
    lines += ["", "Goals, at the precision with the fewest bytes:", ""]
    for size, goal in GOALS.items():
        if size not in (medium, LARGE):
            continue
        for model in PAPER_OPTIONS:
            ratio = best[model][size]
            lines.append(f"- {model.upper()} at {size}²: {ratio:.2f}x the paper's bytes at "
                         f"that size (goal {goal}x: {'met' if ratio <= goal else 'missed'})")
    return [*lines, ""]
