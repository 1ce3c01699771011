"""What ``btfcl info`` reports about a BTF: format, sizes, direction sets, value range."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
from tqdm import tqdm

from btfcl.core.btf import Btf
from btfcl.core.directions import DirectionSet


def _directions(d: DirectionSet) -> dict:
    return {
        "name": d.name, "count": len(d),
        "theta_deg": [float(d.theta_deg.min()), float(d.theta_deg.max())],
        "rings": int(np.unique(np.round(d.theta_deg, 6)).size),
    }


def value_statistics(btf: Btf, progress: bool = False) -> dict:
    """Minimum, maximum and mean per channel over all finite values, and the non-finite count."""
    low = np.full(3, np.inf)
    high = np.full(3, -np.inf)
    total = np.zeros(3)
    count = np.zeros(3)
    nonfinite = 0
    for tile in tqdm(btf.tiles(), total=len(btf.tile_grid()), desc="scanning values",
                     unit="tile", disable=not progress, leave=False):
        values = tile.data.reshape(-1, 3).astype(np.float64)
        finite = np.isfinite(values)
        nonfinite += int((~finite).sum())
        masked = np.where(finite, values, np.nan)
        if finite.any():
            low = np.fmin(low, np.nanmin(masked, axis=0))
            high = np.fmax(high, np.nanmax(masked, axis=0))
            total += np.nansum(masked, axis=0)
            count += finite.sum(axis=0)
    mean = np.divide(total, count, out=np.full(3, np.nan), where=count > 0)
    return {"min_rgb": low.tolist(), "max_rgb": high.tolist(), "mean_rgb": mean.tolist(),
            "nonfinite": nonfinite}


def describe(btf: Btf, statistics: bool = True, progress: bool = False) -> dict:
    """JSON-ready description of a BTF; ``statistics`` scans all values once."""
    nv, nl, h, w, _ = btf.shape
    info = {
        "format": btf.provenance.get("format", "memory"),
        "views": _directions(btf.views), "lights": _directions(btf.lights),
        "height": h, "width": w,
        "samples_per_texel": nv * nl,
        "float32_bytes": btf.nbytes,
        "value_scale": btf.value_scale,
        "provenance": btf.provenance,
    }
    if statistics:
        info["values"] = value_statistics(btf, progress)
    return info


def _rgb(values: list[float]) -> str:
    return " ".join(f"{v:.4g}" for v in values)


def format_description(info: dict) -> str:
    """Human-readable lines for :func:`describe`'s dictionary."""
    def directions(d: dict) -> str:
        return (f"{d['count']} ({d['name']}, theta {d['theta_deg'][0]:g}..{d['theta_deg'][1]:g}"
                f" deg, {d['rings']} rings)")

    lines = [
        f"format      {info['format']}",
        f"texels      {info['width']} x {info['height']} (width x height)",
        f"views       {directions(info['views'])}",
        f"lights      {directions(info['lights'])}",
        f"size        {info['float32_bytes'] / 2**20:.1f} MiB as float32 "
        f"({info['samples_per_texel']} samples per texel)",
        f"value scale {info['value_scale']:g}",
    ]
    if "values" in info:
        v = info["values"]
        lines += [f"min RGB     {_rgb(v['min_rgb'])}", f"max RGB     {_rgb(v['max_rgb'])}",
                  f"mean RGB    {_rgb(v['mean_rgb'])}"]
        if v["nonfinite"]:
            lines.append(f"NON-FINITE  {v['nonfinite']} values are NaN or infinite")
    source = {k: v for k, v in info["provenance"].items() if k not in ("format",)}
    if source:
        lines.append("provenance  " + ", ".join(f"{k}={v}" for k, v in source.items()))
    return "\n".join(lines)


def format_model(manifest: dict) -> str:
    """Human-readable lines for a fitted model's manifest."""
    fit, storage = manifest.get("fit", {}), manifest.get("storage", {})
    parameters = ", ".join(f"{k}={v}" for k, v in manifest["parameters"].items())
    lines = [
        f"model       {manifest['model']} ({parameters})",
        f"software    btfcl {manifest.get('software', {}).get('version', '?')}, schema "
        f"{manifest.get('schema_version')}",
    ]
    if fit:
        lines.append(f"fit eps     avg {fit['eps_avg']:.5g}, min {fit['eps_min']:.5g}, max "
                     f"{fit['eps_max']:.5g} (RMSE {fit['rmse']:.4g}, {fit['precision']} "
                     "textures)")
        if "iterations_run" in fit:
            lines.append(f"iterations  {fit['iterations_run']} ({fit['status']})")
        if "lm" in fit:
            lines.append(format_lm(fit["lm"]))
        seconds = fit.get("seconds", {})
        lines.append(f"fit time    {sum(seconds.values()):.1f} s (" + ", ".join(
            f"{k} {v:.1f}" for k, v in seconds.items()) + ")")
    if storage:
        lines.append(f"per texel   {storage['paper_values_per_texel']:.1f} values, "
                     f"{storage['paper_bytes_per_texel']:.1f} bytes by the paper's rule; "
                     f"{storage['stored_bytes_per_texel']:.1f} bytes stored")
    if fit.get("mip_levels"):
        lines.append(format_levels(fit["mip_levels"], storage))
    textures = manifest.get("textures", {})
    layers = {name: sum(len(f) for f in entry["files"]) for name, entry in textures.items()}
    lines.append("textures    " + ", ".join(
        f"{name} ({entry['precision']}, {layers[name]} layer{'s' * (layers[name] != 1)})"
        for name, entry in textures.items()))
    return "\n".join(lines)


def format_texture_bytes(textures: dict[str, dict], texels: int) -> str:
    """A table of a model output's textures (:func:`btfcl.output.model.texture_bytes`): bytes
    uploaded to the GPU and in files, in all and per texel of the material."""
    rows = [("texture", "precision", "layers", "GPU bytes", "per texel", "file bytes",
             "per texel")]
    for name, t in [*textures.items(), ("total", {
            "precision": "", "layers": sum(t["layers"] for t in textures.values()),
            "uploaded_bytes": sum(t["uploaded_bytes"] for t in textures.values()),
            "file_bytes": sum(t["file_bytes"] for t in textures.values())})]:
        rows.append((name, t["precision"], str(t["layers"]), str(t["uploaded_bytes"]),
                     f"{t['uploaded_bytes'] / texels:.1f}", str(t["file_bytes"]),
                     f"{t['file_bytes'] / texels:.1f}"))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    return "\n".join("  " + "  ".join(cell.ljust(w) if i < 2 else cell.rjust(w)
                                      for i, (cell, w) in enumerate(zip(row, widths,
                                                                        strict=True)))
                     for row in rows)


def format_levels(levels: list[dict], storage: dict) -> str:
    """A line for a fit's mip levels (the manifest's ``fit.mip_levels``): how many, down to
    which size, how they were made and their bytes."""
    last = levels[-1]
    return (f"mip levels  {len(levels)} down to {last['width']} x {last['height']} texels "
            f"({last['rule']}), {storage.get('mip_level_bytes', 0) / 2**10:.1f} KiB, "
            f"+{storage.get('mip_level_share', 0.0):.1%} on their textures")


def format_lm(histograms: dict) -> str:
    """Lines for a lobe fit's Levenberg-Marquardt histograms: problems per status and a
    coarse histogram of iterations."""
    status = histograms.get("status", {})
    total = sum(status.values()) or 1
    lines = ["LM status   " + ", ".join(f"{name} {count} ({100 * count / total:.1f}%)"
                                        for name, count in status.items())]
    iterations = {int(k): v for k, v in histograms.get("iterations", {}).items()}
    if iterations:
        edges = [0, 5, 10, 20, 50, 100, 200, max(iterations) + 1]
        buckets = []
        for low, high in pairwise(edges):
            count = sum(v for k, v in iterations.items() if low <= k < high)
            if count:
                buckets.append(f"{low}-{high - 1}: {count}")
        lines.append("LM steps    " + ", ".join(buckets))
    return "\n".join(lines)
