"""Lobe-model benchmarks: LAF, SLAF and RF fit time, memory and error at the paper's settings
(the comparison with scipy is benchmarks/lm_baseline.py)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from benchmarks.common import fit_flags, run_measured
from btfcl.cli.summary import format_lm

PAPER_TIME = "several hours"
# seconds on these 2-core machines (the fit-time goals of docs/benchmarks.md, "The speed
# goals against what bounds them")
GOALS = {"laf": 120, "slaf": 240, "rf": 240}


def _fit_table(size: int) -> list[str]:
    lines = [f"## LAF, SLAF and RF at the paper's settings ({size}² texels, UBO2003, 2 lobes)",
             "", f"Stone, {size}² texels, 81 x 81 directions, streamed from a chunked store; "
             "each fit in its own process (`btfcl fit --model M --lobes 2`, defaults otherwise: "
             "3 starts, at most 50 LM iterations), peak memory of that process. SLAF and RF "
             "include the LAF fit they start from. *CPU s*: the process's user and system "
             "seconds (two busy cores give twice the wall time).", "",
             "| model | fit s | goal s | CPU s | peak GiB | eps avg / min / max | values/texel "
             "(paper rule) | bytes/texel (paper) | stored MiB | paper (2003 hardware) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    notes = []
    with tempfile.TemporaryDirectory() as scratch:
        store = str(Path(scratch) / "stone.zarr")
        run_measured(["synth", "stone", "-o", store, "--size", str(size)])
        for model in ("laf", "slaf", "rf"):
            output = str(Path(scratch) / model)
            text, seconds, cpu, peak = run_measured(["fit", store, "--model", model, "-o",
                                                     output, *fit_flags(model, {"lobes": 2}),
                                                     "--json"])
            summary = json.loads(text)
            lines.append(
                f"| {model.upper()} | {seconds:.1f} | {GOALS[model]} | {cpu:.1f} | {peak:.2f} | "
                f"{summary['eps_avg']:.4f} / {summary['eps_min']:.4f} / "
                f"{summary['eps_max']:.4f} | {summary['paper_values_per_texel']:.0f} | "
                f"{summary['paper_bytes_per_texel']:.0f} | "
                f"{summary['stored_bytes'] / 2**20:.0f} | {PAPER_TIME} |")
            notes.append(f"- {model.upper()}: " + format_lm(summary["lm"]).replace("\n", "; "))
    return [*lines, "", "Levenberg-Marquardt problems (LAF, SLAF: one per texel; RF: one per "
            "texel and view):", "", *notes, ""]


def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines (for a page in the folder ``pages``) of the lobe-model benchmarks."""
    return _fit_table(16 if quick else 256)
