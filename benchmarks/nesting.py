"""eps against the number of lobes, per lobe model and synthetic material: K + 1 lobes nest on
K (docs/models.md, "Lobe models", item 7), so no texel fits worse with more lobes."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from btfcl.core.directions import ubo2003
from btfcl.models import fit_model
from btfcl.synth.materials import material_names
from btfcl.synth.render import synthesize

MODELS = ("laf", "slaf", "rf")
LOBES = (1, 2, 3)


def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines of the table of eps by lobes."""
    size = 16 if quick else 64
    lines = [f"## eps against the number of lobes ({size}² texels)", "",
             f"Every lobe model with 1, 2 and 3 lobes on each synthetic material ({size}² "
             "texels, UBO2003, `fit_model(model, btf, lobes=K, precision='float')`, so that "
             "storage rounding does not enter): eps avg of each fit (the manifest's, the "
             "float textures' error); *worst texel*: the largest increase of a texel's eps "
             "from K to K + 1 lobes over all texels and both steps, relative to its eps with K "
             "(0 or below: no texel fits worse with more lobes; the fit of K + 1 lobes starts "
             "from that of K and keeps it where it is better).", "",
             "| model | material | 1 lobe | 2 lobes | 3 lobes | worst texel |",
             "|---|---|---|---|---|---|"]
    names = ["stone"] if quick else material_names()
    data = {name: synthesize(name, size, ubo2003(), seed=0) for name in names}
    for model in MODELS:
        for name, btf in data.items():
            fits = [fit_model(model, btf, lobes=k, precision="float") for k in LOBES]
            eps = [f.maps["eps"].astype(np.float64) for f in fits]
            worst = max(float(np.max((more - fewer) / np.maximum(fewer, 1e-30)))
                        for fewer, more in itertools.pairwise(eps))
            cells = " | ".join(f"{f.manifest['fit']['eps_avg']:.5f}" for f in fits)
            lines.append(f"| {model.upper()} | {name} | {cells} | {worst:+.1e} |")
    return [*lines, ""]
