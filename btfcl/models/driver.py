"""One fit driver for every model: :func:`fit_model` checks the options and the precision,
streams the BTF's tiles through the model's fitter, accumulates the paper's eps for the
textures stored as half and as float, chooses the precision, and assembles the output with
its manifest. A model supplies what differs as a :class:`btfcl.models.fitter.ModelFitter`."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from btfcl.compute.device import Device
from btfcl.core.btf import Btf
from btfcl.core.precision import HALF_MAX, KINDS, check_precision, choose_precision
from btfcl.models.fitter import FitRun, TileErrors, TileExecutor
from btfcl.models.registry import get_spec
from btfcl.output.model import ModelOutput, TextureSet, direction_textures, storage_summary


class ErrorAccumulator:
    """The paper's eps per texel and the RMSE of the model stored as half and as float,
    accumulated tile by tile in any order (sums are taken in grid order), so the fit can
    choose the precision."""

    def __init__(self, height: int, width: int, pairs: int):
        self.pairs = pairs
        self.eps = {k: np.zeros((height, width)) for k in KINDS}
        self.squared: dict[str, dict[tuple[int, int], float]] = {k: {} for k in KINDS}
        self.values = dict.fromkeys(KINDS, 0)

    def add(self, rows: slice, cols: slice, errors: TileErrors) -> None:
        """Record the errors of texels (rows, cols)."""
        for kind, (eps_sum, squared_sum) in errors.items():
            self.eps[kind][rows, cols] = eps_sum / self.pairs
            self.squared[kind][rows.start, cols.start] = float(squared_sum)
            self.values[kind] += eps_sum.size * self.pairs * 3

    def summary(self, kind: str) -> dict:
        eps = self.eps[kind]
        squared = sum(value for _, value in sorted(self.squared[kind].items()))
        return {"eps_avg": float(eps.mean()), "eps_min": float(eps.min()),
                "eps_max": float(eps.max()),
                "rmse": float(np.sqrt(squared / max(self.values[kind], 1)))}

    def mean_eps(self) -> dict[str, float]:
        return {k: float(e.mean()) for k, e in self.eps.items()}

    def report(self, precision: str) -> dict:
        """The fit's error summary for the manifest: the exported model's, and both."""
        return {**self.summary(precision), "precision": precision,
                "as_half": self.summary("half"), "as_float": self.summary("float")}


def model_output(btf: Btf, model: str, parameters: dict, textures: dict[str, TextureSet],
                 paper_storage: dict, fit: dict) -> ModelOutput:
    """A fit's output: its textures plus both direction sets' lookup textures, and the
    manifest fields every model writes (storage counted over all textures)."""
    textures = {**textures, **direction_textures("views", btf.views),
                **direction_textures("lights", btf.lights)}
    manifest = {
        "model": model, "parameters": parameters,
        "height": btf.height, "width": btf.width,
        "views": btf.views.to_dict(), "lights": btf.lights.to_dict(),
        "value_scale": btf.value_scale,
        "provenance": btf.provenance,
        "storage": {**paper_storage, **storage_summary(textures, btf.height * btf.width)},
        "fit": fit,
    }
    return ModelOutput(manifest, textures)


def fit_model(model: str, btf: Btf, precision: str = "auto",
              tile_shape: tuple[int, int] | None = None, device: Device | None = None,
              progress: bool = False, log: Callable[[str], None] | None = None,
              executor: TileExecutor | None = None, **options) -> ModelOutput:
    """Fit ``model`` (a registered model's name, :func:`btfcl.models.registry.specs`) to
    ``btf``.

    Parameters
    ----------
    precision : {"auto", "half", "float"}
        Precision of the textures the model lets choose; "auto" takes half floats unless they
        raise eps by more than 1%.
    tile_shape : (rows, cols), optional
        Texel tile; the result does not depend on it beyond float32 rounding.
    device : Device, optional
        The OpenCL device (default: :func:`btfcl.compute.device.get_device`).
    executor : TileExecutor, optional
        Where the tiles run (default: in this process; :mod:`btfcl.cluster` runs them on a
        Dask cluster).
    **options
        The model's options (``btfcl.models.registry.get_spec(model).options``); the rest
        take their defaults.
    """
    spec = get_spec(model)
    options = spec.check_options(options)
    check_precision(precision)
    spec.check(options, btf.shape)
    run = FitRun(spec.name, btf, tile_shape or btf.default_tile_shape(spec.fitter.tile_bytes),
                 device, progress, log, executor)
    fitter = spec.fitter(run, options)
    fitter.prepare()
    nv, nl, height, width, _ = btf.shape
    errors = ErrorAccumulator(height, width, nv * nl)
    main_pass = fitter.main_pass or spec.name.upper()
    for rows, cols, part in run.map_tiles(fitter.tile_work(), main_pass):
        fitter.keep(rows, cols, part.values)
        errors.add(rows, cols, part.errors)
    chosen = choose_precision(precision, errors.mean_eps(), fitter.largest() < HALF_MAX)
    report = errors.report(chosen)
    parameters = fitter.parameters()
    run.log(f"{spec.label(parameters)}: eps avg {report['eps_avg']:.5g} ({chosen} "
            f"{fitter.precision_of}){fitter.note()}")
    fit = {**report, "seconds": run.timer.rounded(), **fitter.summary(),
           "tile_shape": list(run.tile_shape)}
    output = model_output(btf, spec.name, parameters, fitter.textures(chosen),
                          spec.storage(parameters, btf.shape), fit)
    output.maps.update(fitter.maps())
    return output
