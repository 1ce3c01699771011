"""The tail of each fit's per-sample error: every synthetic material fitted with every model at
the paper's settings, and the RGB error norm of its samples as a mean (the paper's eps
averaged over texels), a 99.9th percentile and a maximum (btfcl.core.metrics.evaluate), so
that fits that go wrong on a few texels show."""

from __future__ import annotations

import tempfile
from pathlib import Path

from benchmarks.common import PAPER_OPTIONS
from btfcl.core.directions import ubo2003
from btfcl.core.metrics import evaluate
from btfcl.models import fit_model, open_btf_or_model, specs
from btfcl.output.model import write_model
from btfcl.synth.materials import material_names
from btfcl.synth.render import synthesize


def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines of the error-tail table."""
    size = 16 if quick else 64
    lines = [f"## The tail of the per-sample error ({size}² texels, paper settings)", "",
             "Per material and model (LAF, SLAF, RF 2 lobes, PCA 16, LPCA 32 x 8; UBO2003): "
             "the RGB error norm of each (view, light, texel) sample of the fit against its "
             "data, as a mean (eps avg), a 99.9th percentile (to 0.8%: "
             "`btfcl.core.metrics.ErrorTail`) and a maximum, each also as a multiple of the "
             "mean, from `btfcl eval` (the same report).", "",
             "| material | model | mean | 99.9% | max | 99.9% x mean | max x mean |",
             "|---|---|---|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as scratch:
        for material in (["stone", "metal"] if quick else material_names()):
            data = synthesize(material, size, ubo2003(), seed=0)
            for model, options in PAPER_OPTIONS.items():
                folder = Path(scratch) / f"{material}-{model}"
                write_model(fit_model(model, data, **options), folder)
                report = evaluate(open_btf_or_model(folder), data, ciede2000=False)
                label = model.upper() + specs()[model].label(options)[len(model):]
                mean = report.eps_avg
                lines.append(f"| {material} | {label} | {mean:.4f} | {report.error_tail:.4f} | "
                             f"{report.error_max:.4f} | {report.error_tail / mean:.1f} | "
                             f"{report.error_max / mean:.1f} |")
    return [*lines, ""]
