"""What each storage precision adds to eps, per model and synthetic material: one fit of
each model at the paper's settings (32² texels, UBO2003) measures the eps of every precision
its fit can store in the same pass (the manifest's ``as_<precision>``), and ``auto`` takes the
fewest bytes within 1% of float's."""

from __future__ import annotations

from pathlib import Path

from benchmarks.common import PAPER_OPTIONS
from btfcl.core.directions import ubo2003
from btfcl.core.precision import HALF_TOLERANCE
from btfcl.models import fit_model, specs
from btfcl.synth.materials import material_names
from btfcl.synth.render import synthesize

ORDER = ("snorm8", "rgb9e5", "half")       # the reduced precisions, as the table lists them


def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines of the precision table."""
    size = 16 if quick else 32
    lines = [f"## What each storage precision costs ({size}², paper settings)", "",
             f"Each model at the paper's settings fitted once per synthetic material ({size}² "
             "texels, UBO2003, `fit_model(model, btf)`); the fit measures the eps of every "
             "precision it can store in the same pass (`manifest['fit']['as_<precision>']`). "
             "Each cell is that precision's eps over float's, minus 1; *auto* is the precision "
             f"`auto` stored: the fewest bytes within {HALF_TOLERANCE:.0%} of float's eps, "
             "with every value in the half-float range. snorm8: 8-bit PCA Eigen-Textures and "
             "LPCA Eigen-BRDFs; rgb9e5: shared-exponent albedos and scales with half-float "
             "lobes; half: half floats throughout (lobe models: lobes too).", "",
             "| model | material | eps float | snorm8 | rgb9e5 | half | auto |",
             "|---|---|---|---|---|---|---|"]
    names = ["stone", "metal"] if quick else material_names()
    data = {name: synthesize(name, size, ubo2003(), seed=0) for name in names}
    for model, options in PAPER_OPTIONS.items():
        label = model.upper() + specs()[model].label(options)[len(model):]
        for name, btf in data.items():
            fit = fit_model(model, btf, **options).manifest["fit"]
            exact = fit["as_float"]["eps_avg"]
            cells = [f"{fit[f'as_{kind}']['eps_avg'] / exact - 1:+.2%}"
                     if f"as_{kind}" in fit else "-" for kind in ORDER]
            lines.append(f"| {label} | {name} | {exact:.4f} | {' | '.join(cells)} | "
                         f"{fit['precision']} |")
    return [*lines, ""]
