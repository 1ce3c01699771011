"""Fitting a BTF with NaN or infinite samples (``btfcl fit --mask-nonfinite``): the EM fit
described in :mod:`btfcl.core.masking`."""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from btfcl.core.btf import Btf
from btfcl.core.errors import BtfclError
from btfcl.core.masking import ModelFill, count_masked, filled, mean_fill
from btfcl.core.metrics import evaluate
from btfcl.models import fit_model, load_model
from btfcl.output.model import ModelOutput, write_model

DEFAULT_PASSES = 2


def fit_masked(model: str, btf: Btf, passes: int = DEFAULT_PASSES,
               log: Callable[[str], None] | None = None, **options) -> ModelOutput:
    """``fit_model(model, btf, **options)`` with the BTF's non-finite samples masked (module
    docstring); the output's manifest reports eps over the finite samples and, under
    ``fit.masked``, the masked counts and passes."""
    if passes < 1:
        raise BtfclError(f"masking needs at least 1 pass, got {passes}")
    count = count_masked(btf, options.get("tile_shape"))
    if log and count.samples:
        log(f"masking {count.samples} non-finite samples in {count.texels} texels "
            f"({passes} passes)")
    fill: Callable[..., np.ndarray] = mean_fill
    with tempfile.TemporaryDirectory() as scratch:
        for index in range(passes if count.samples else 1):
            output = fit_model(model, filled(btf, fill), log=log, **options)
            folder = Path(scratch) / str(index)
            write_model(output, folder)
            decoded = load_model(folder)
            fill = ModelFill(decoded)
        report = evaluate(decoded.btf(), btf, tile_shape=options.get("tile_shape"),
                          ciede2000=False, masked=True)
    if count.samples:
        output.maps.pop("eps")         # it measured the filled data, not the finite samples
    output.manifest["fit"].update(
        eps_avg=report.eps_avg, eps_min=report.eps_min, eps_max=report.eps_max,
        rmse=report.rmse,
        masked={"samples": count.samples, "texels": count.texels,
                "passes": passes if count.samples else 0})
    return output
