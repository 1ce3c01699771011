"""One fit driver for every model: :func:`fit_model` checks the options and the precision,
streams the BTF's tiles through the model's fitter, accumulates the paper's eps for the
textures stored as half and as float, chooses the precision, and assembles the output with
its manifest. A model supplies what differs as a :class:`btfcl.models.fitter.ModelFitter`."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from btfcl.compute.device import Device
from btfcl.core.btf import Btf
from btfcl.core.errors import BtfclError
from btfcl.core.memory import release_kept_memory
from btfcl.core.precision import (
    HALF_MAX,
    KINDS,
    check_precision,
    choose_precision,
)
from btfcl.core.resample import area_filtered
from btfcl.models.fitter import FitRun, ModelFitter, TileErrors, TileExecutor
from btfcl.models.registry import get_spec
from btfcl.models.spec import ModelSpec
from btfcl.output.levels import halve, level_count, level_layout
from btfcl.output.model import ModelOutput, TextureSet, direction_textures, storage_summary
from btfcl.output.textures import SlotLayout

LEVEL_MEMORY_BYTES = 512 * 2**20   # a mip level's data up to this size is read into memory


class ErrorAccumulator:
    """The paper's eps per texel and the RMSE of the model stored in each precision kind the
    fit measures, accumulated tile by tile in any order (sums are taken in grid order), so
    the fit can choose the precision."""

    def __init__(self, height: int, width: int, pairs: int, kinds: tuple[str, ...] = KINDS):
        self.pairs = pairs
        self.eps = {k: np.zeros((height, width)) for k in kinds}
        self.squared: dict[str, dict[tuple[int, int], float]] = {k: {} for k in kinds}
        self.values = dict.fromkeys(kinds, 0)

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
        """The fit's error summary for the manifest: the exported model's, and that of every
        precision measured (``as_half``, ``as_float``, ``as_snorm8``, ``as_rgb9e5``)."""
        return {**self.summary(precision), "precision": precision,
                **{f"as_{kind}": self.summary(kind) for kind in self.eps}}


def model_output(btf: Btf, model: str, parameters: dict, textures: dict[str, TextureSet],
                 paper_storage: dict, fit: dict) -> ModelOutput:
    """A fit's output: its textures plus the lookup textures of the direction sets its
    runtime looks up (none for LAF, the views for SLAF and RF), and the manifest fields
    every model writes (storage counted over all textures)."""
    sets = {"views": btf.views, "lights": btf.lights}
    textures = dict(textures)
    for name in get_spec(model).glsl.directions:
        textures.update(direction_textures(name, sets[name]))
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


def main_pass(spec: ModelSpec, fitter: ModelFitter, description: str = "") -> ErrorAccumulator:
    """Run ``fitter``'s preparation and main pass over its run's tiles, keeping each tile's
    values; the errors of every texel."""
    run = fitter.run
    fitter.prepare()
    nv, nl, height, width, _ = run.btf.shape
    errors = ErrorAccumulator(height, width, nv * nl, fitter.kinds)
    description = description or fitter.main_pass or spec.name.upper()
    for rows, cols, part in run.map_tiles(fitter.tile_work(), description):
        fitter.keep(rows, cols, part.values)
        errors.add(rows, cols, part.errors)
    return errors


class LevelOverflow(BtfclError):
    """A mip level whose values do not fit the half-float textures chosen for level 0."""


def repacked(texture: TextureSet, level: int, layout: SlotLayout) -> list[np.ndarray]:
    """The slots of ``texture`` (a level's fit, in the level's own atlas) placed in the
    atlas of level ``level`` of ``layout`` (level 0's), as the GL texture's level holds
    them."""
    target = level_layout(layout, level)
    arrays = [np.zeros(target.array_shape(a), texture.arrays[0].dtype)
              for a in range(target.arrays)]
    rows, cols = slice(0, target.height), slice(0, target.width)
    for slot in range(target.count):
        target.put(arrays, slot, rows, cols, texture.layout.get(texture.arrays, slot, rows, cols))
    return arrays


def add_levels(spec: ModelSpec, fitter: ModelFitter, textures: dict[str, TextureSet],
               precision: str) -> list[dict]:
    """Add every mip level (:mod:`btfcl.output.levels`) to the per-texel ``textures`` of a
    finished fit in ``precision``, by the fitter's ``mip_rule``; a summary per level."""
    run = fitter.run
    per_texel = [name for name, t in textures.items() if isinstance(t.layout, SlotLayout)]
    height, width = run.btf.height, run.btf.width
    count = level_count(height, width)
    if count == 0:
        run.log(f"no mip levels: {width} x {height} texels cannot be halved (a side is odd)")
    if fitter.mip_rule == "filtered":      # exact: the model is linear in these textures
        values = fitter.textures("float")
        for name in per_texel:
            arrays = values[name].arrays
            for k in range(1, count + 1):
                arrays = [halve(a) for a in arrays]
                textures[name].levels.append(fitter.level_slots(
                    arrays, level_layout(textures[name].layout, k), textures[name].precision))
        summaries = [{"level": k, "height": height >> k, "width": width >> k,
                      "rule": "filtered"} for k in range(1, count + 1)]
        for summary in summaries:
            run.log(f"mip level {summary['level']}: {summary['width']} x "
                    f"{summary['height']} texels, filtered")
        return summaries
    summaries, source = [], run.btf
    for k in range(1, count + 1):
        source = area_filtered(source, (height >> k, width >> k), {"mip_level": k},
                               LEVEL_MEMORY_BYTES)
        # levels run in this process: their data exist only here, filtered from level 0
        level_run = FitRun(spec.name, source, run.tile_shape, run.device, run.progress,
                           run.log)
        level = fitter.level_fitter(level_run)
        errors = main_pass(spec, level, f"{spec.name.upper()} mip level {k}/{count}")
        if precision in fitter.half_ranged and level.largest() >= HALF_MAX:
            raise LevelOverflow(f"mip level {k} of the {spec.name} fit holds values beyond "
                                f"{precision} precision's {HALF_MAX}; choose float textures")
        fitted = level.textures(precision)
        for name in per_texel:
            textures[name].levels.append(repacked(fitted[name], k, textures[name].layout))
        summary = errors.summary(precision)
        summaries.append({"level": k, "height": height >> k, "width": width >> k,
                          "rule": fitter.mip_rule, "eps_avg": summary["eps_avg"],
                          "seconds": level_run.timer.rounded()})
        run.log(f"mip level {k}: {width >> k} x {height >> k} texels, {fitter.mip_rule}, "
                f"eps avg {summary['eps_avg']:.5g}")
    return summaries


def fit_model(model: str, btf: Btf, precision: str = "auto",
              tile_shape: tuple[int, int] | None = None, device: Device | None = None,
              progress: bool = False, log: Callable[[str], None] | None = None,
              executor: TileExecutor | None = None, mipmaps: bool = False,
              **options) -> ModelOutput:
    """Fit ``model`` (a registered model's name, :func:`btfcl.models.registry.specs`) to
    ``btf``.

    Parameters
    ----------
    precision : {"auto", "snorm8", "rgb9e5", "half", "float"}
        Precision of the textures the model lets choose ("snorm8": signed normalised 8-bit,
        PCA and LPCA; "rgb9e5": shared-exponent RGB colours and half-float lobes, lobe models
        only); "auto" takes the one of fewest bytes that raises eps by at most 1%.
    tile_shape : (rows, cols), optional
        Texel tile; the result does not depend on it beyond float32 rounding.
    device : Device, optional
        The OpenCL device (default: :func:`btfcl.compute.device.get_device`).
    executor : TileExecutor, optional
        Where the tiles run (default: in this process; :mod:`btfcl.cluster` runs them on a
        Dask cluster).
    mipmaps : bool
        Add every mip level of the per-texel textures (:mod:`btfcl.output.levels`), each by
        the model's rule: filtered from level 0 where the model is linear in the textures
        (PCA), fitted to the area-filtered data otherwise (LAF, SLAF, RF; LPCA assigns and
        projects them on level 0's clusters). Levels are fitted in this process.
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
    errors = main_pass(spec, fitter)
    release_kept_memory()       # the tiles are done: the textures take their pages
    chosen = choose_precision(precision, errors.mean_eps(), fitter.largest() < HALF_MAX,
                              fitter.half_ranged)
    report = errors.report(chosen)
    parameters = fitter.parameters()
    run.log(f"{spec.label(parameters)}: eps avg {report['eps_avg']:.5g} ({chosen} "
            f"{fitter.precision_of}){fitter.note(chosen)}")
    fit = {**report, "seconds": run.timer.rounded(), **fitter.summary(chosen),
           "tile_shape": list(run.tile_shape)}
    textures = fitter.textures(chosen)
    if mipmaps:
        start = time.perf_counter()
        try:
            fit["mip_levels"] = add_levels(spec, fitter, textures, chosen)
        except LevelOverflow as overflow:
            if precision != "auto":
                raise
            run.log(f"{overflow}: all textures stored as float")
            chosen = "float"
            fit.update({**errors.report(chosen), **fitter.summary(chosen)})
            textures = fitter.textures(chosen)
            fit["mip_levels"] = add_levels(spec, fitter, textures, chosen)
        fit["seconds"]["mip_levels"] = round(time.perf_counter() - start, 3)
    output = model_output(btf, spec.name, parameters, textures,
                          spec.storage(parameters, btf.shape), fit)
    if mipmaps:
        output.manifest["mip_levels"] = len(fit["mip_levels"])
    output.maps.update(fitter.maps(chosen))
    output.maps["eps"] = errors.eps[chosen].astype(np.float32)   # the paper's eps per texel
    release_kept_memory()       # and the page cache the output is written through
    return output
