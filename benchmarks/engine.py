"""The runtime in an engine's setting: a tiled plane seen at a grazing angle, filtered with
nearest texels, bilinearly and with mip levels, against a supersampled reference, with the
frame time of each; the mip levels' bytes and fit time; and the frame time against the
number of lights. Rendered by the moderngl host (btfcl.glsl.host.RuntimeModel.render_view)
through the mesh shader."""

from __future__ import annotations

import math
import tempfile
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.common import PAPER_OPTIONS
from btfcl.core.directions import ubo2003
from btfcl.glsl.host import PlaneView, RuntimeModel, standalone_context
from btfcl.glsl.lights import Light
from btfcl.models import fit_model, specs
from btfcl.output.model import write_model
from btfcl.synth.render import synthesize

GRAZING = PlaneView(camera=(0.0, -3.2, 0.45), target=(0.0, 0.6, 0.0), tiles=8.0, extent=2.0)
SUN = [Light((0.3, 0.5, 0.8), intensity=1.0)]
SUPERSAMPLE = 4                      # 4 x 4 = 16 samples per pixel in the reference
LIGHT_COUNTS = (1, 2, 4, 8)
FILTERS = ("nearest", "bilinear", "magnified", "mipmap", "trilinear")
TAPS = (1, 2, 3, 4)          # the mipmap filter's taps at most, in the trade-off table


@dataclass(frozen=True)
class Timing:
    """How a frame time is measured: ``repeats`` means, each over at least ``frames`` frames
    and ``least_seconds``, the least of them kept (the machine is shared; the least is the
    least disturbed)."""

    frames: int
    repeats: int
    least_seconds: float


FULL = Timing(frames=5, repeats=3, least_seconds=0.2)
QUICK = Timing(frames=2, repeats=1, least_seconds=0.0)


def _lights(count: int) -> list[Light]:
    """``count`` directional lights spread around the zenith."""
    angles = np.linspace(0, 2 * np.pi, count, endpoint=False)
    return [Light((0.5 * np.cos(a), 0.5 * np.sin(a), 0.8), intensity=1.0 / count)
            for a in angles]


def _seconds(runtime: RuntimeModel, lights: list[Light], pixels: tuple[int, int],
             timing: Timing, filtering: str = "nearest", taps: int | None = None) -> float:
    """Seconds of a frame of the grazing view, measured as ``timing`` says."""
    return min(_mean_seconds(runtime, lights, pixels, timing, filtering, taps)
               for _ in range(timing.repeats))


def _mean_seconds(runtime: RuntimeModel, lights: list[Light], pixels: tuple[int, int],
                  timing: Timing, filtering: str = "nearest",
                  taps: int | None = None) -> float:
    """One mean frame time of the grazing view, over at least ``timing``'s frames and
    seconds."""
    frames = timing.frames
    if timing.least_seconds:
        probe = runtime.view_seconds(GRAZING, lights, pixels, filtering, 1, taps)
        frames = max(frames, math.ceil(timing.least_seconds / probe))
    return runtime.view_seconds(GRAZING, lights, pixels, filtering, frames, taps)


def _against_nearest(runtime: RuntimeModel, pixels: tuple[int, int], timing: Timing,
                     filtering: str, taps: int | None = None) -> tuple[float, float]:
    """A filter's frame seconds and their ratio to nearest texels', the two timed in turn
    ``timing.repeats`` times, the least of each kept: a ratio measured side by side."""
    pairs = [(_mean_seconds(runtime, SUN, pixels, timing, filtering, taps),
              _mean_seconds(runtime, SUN, pixels, timing)) for _ in range(timing.repeats)]
    seconds = min(p[0] for p in pairs)
    return seconds, seconds / min(p[1] for p in pairs)


def _filter_rows(label: str, runtime: RuntimeModel, pixels: tuple[int, int], timing: Timing,
                 data_range: float) -> tuple[list[str], str]:
    """A table row per filter: errors, frame time, and both against nearest texels; and a
    row of the mipmap filter's far error and frame time over nearest texels' per number of
    taps at most."""
    width, height = pixels
    big = runtime.render_view(GRAZING, SUN, (width * SUPERSAMPLE, height * SUPERSAMPLE))
    reference = big.reshape(height, SUPERSAMPLE, width, SUPERSAMPLE, 4).mean(axis=(1, 3))
    covered = reference[..., 3] == 1.0            # pixels the plane covers entirely
    far = covered.copy()
    far[height // 2:] = False                     # the upper half: the far, minified plane

    def error(filtering: str, taps: int | None = None) -> np.ndarray:
        image = runtime.render_view(GRAZING, SUN, pixels, filtering, taps)
        return np.abs(image[..., :3] - reference[..., :3]).mean(axis=-1) / data_range

    errors_of = {filtering: error(filtering) for filtering in FILTERS}
    nearest = errors_of["nearest"][far].mean()
    rows = []
    for filtering, errors in errors_of.items():
        seconds, ratio = (_against_nearest(runtime, pixels, timing, filtering)
                          if filtering != "nearest" else (_seconds(runtime, SUN, pixels,
                                                                   timing), 1.0))
        rows.append(f"| {label} | {filtering} | {errors[covered].mean():.4f} | "
                    f"{errors[far].mean():.4f} | {errors[far].mean() / nearest:.2f} | "
                    f"{seconds * 1e3:.1f} | {ratio:.2f} |")
    cells = []
    for taps in TAPS:
        _, ratio = _against_nearest(runtime, pixels, timing, "mipmap", taps)
        cells.append(f"{error('mipmap', taps)[far].mean() / nearest:.2f} / {ratio:.2f}")
    return rows, f"| {label} | " + " | ".join(cells) + " |"


def _level_row(label: str, manifest: dict) -> str:
    """The mip levels of a fit: rule, levels, extra bytes and the levels' fit seconds."""
    levels = manifest["fit"]["mip_levels"]
    storage = manifest["storage"]
    seconds = manifest["fit"]["seconds"]["mip_levels"]
    return (f"| {label} | {levels[0]['rule']} | {len(levels)} | "
            f"{storage['mip_level_bytes'] / 2**10:.1f} | {storage['mip_level_share']:.1%} | "
            f"{seconds:.1f} |")


def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines of the engine benchmarks."""
    size, pixels, timing = (16, (128, 128), QUICK) if quick else (64, (512, 512), FULL)
    data = synthesize("stone", size, ubo2003(), seed=0)
    data_range = float(data.to_array().max())
    ctx = standalone_context()
    filters, lights, levels, taps = [], [], [], []
    with tempfile.TemporaryDirectory() as scratch, ExitStack() as owned:
        owned.callback(ctx.release)
        for model, options in PAPER_OPTIONS.items():
            folder = Path(scratch) / model
            output = fit_model(model, data, mipmaps=True, **options)
            write_model(output, folder)
            label = model.upper() + specs()[model].label(options)[len(model):]
            levels.append(_level_row(label, output.manifest))
            runtime = RuntimeModel(ctx, folder)
            try:
                rows, tap_row = _filter_rows(label, runtime, pixels, timing, data_range)
                filters += rows
                taps.append(tap_row)
                times = [_seconds(runtime, _lights(n), pixels, timing) for n in LIGHT_COUNTS]
            finally:
                runtime.release()
            added = (times[-1] - times[0]) / (LIGHT_COUNTS[-1] - 1)
            lights.append(f"| {label} | " + " | ".join(f"{t * 1e3:.1f}" for t in times)
                          + f" | {added * 1e3:.1f} |")
    w, h = pixels
    return [
        f"## Filtering a tiled plane at a grazing angle ({w} x {h})", "",
        f"Stone, {size}² texels (UBO2003), fitted at the paper's settings, tiled "
        f"{GRAZING.tiles:g} x {GRAZING.tiles:g} times over a plane seen from "
        f"{GRAZING.camera[2]:g} above it (`benchmarks/engine.py`), one directional light, "
        "through the mesh shader (`mesh_fragment_source`) on the moderngl host. Error: mean "
        "absolute difference per pixel (RGB mean) from a reference of 16 samples per pixel "
        f"(rendered at {SUPERSAMPLE}x the resolution with nearest texels and averaged), in "
        "units of the data range, over every pixel the plane covers and over those of the "
        "image's upper half, where the far plane is minified. Frame: the least of "
        f"{timing.repeats} means, each over at least {timing.frames} frames and "
        f"{timing.least_seconds:g} s; "
        "*x nearest*: the far error and the frame time over nearest texels', the frame "
        "times taken in turn with nearest's (so a ratio is not the quotient of two rows' "
        "frame ms, which were timed apart). The mip filter's goal: at most 2x nearest's "
        "frame time with at most half its far error.",
        "",
        "| model | filtering | error | error (far) | far error x nearest | frame ms | "
        "frame x nearest |", "|---" * 7 + "|", *filters, "",
        "*bilinear* blends the four texels around the sample everywhere, *magnified* only "
        "where the material is magnified (level of detail from the uv derivatives below 0) "
        "and takes the nearest texel elsewhere. The level filters average up to 4 taps "
        "along the pixel's footprint (LAF: 3, on every footprint, in a loop of constant "
        "length: `GlslSide.taps`, `constant_taps`), each at the mip level of its share "
        "of it, in one call of "
        "the model's `_taps` function, which looks the directions up once for all taps: "
        "*mipmap* the nearest texel per tap of the coarsest level whose texels are no "
        "larger than the tap's share, *trilinear* the two levels around the share's "
        "blended (two calls); where the whole footprint is under a "
        "texel, *mipmap* takes the nearest texel and *trilinear* blends four (`btfcl fit "
        "--mipmaps`, `mesh_fragment_source(filtering=...)`; docs/glsl-runtime.md, "
        "\"Filtering\").", "",
        "The mipmap filter's taps at most (`mesh_fragment_source(anisotropy=N)`; the "
        "model's by default, above; LAF takes them on every footprint): its far error and "
        "its frame time, each over "
        "nearest texels', for "
        "the same view; fewer taps cover longer stretches of the footprint each, at coarser "
        "levels.", "",
        "| model | " + " | ".join(f"{n} tap{'s' if n > 1 else ''}: far error / frame x "
                                 "nearest" for n in TAPS) + " |",
        "|---" * (len(TAPS) + 1) + "|", *taps, "",
        "Mip levels of those fits (`fit_model(..., mipmaps=True)`): how they are made "
        "(*filtered*: area-filtered textures, exact for a model linear in them; *projected*: "
        "the area-filtered data assigned and projected on level 0's clusters; *refitted*: "
        "each level fitted to the area-filtered data), their bytes, as a share of the "
        "per-texel textures' level 0, and the seconds their fits took.", "",
        "| model | levels made | levels | extra KiB | extra share | levels fit s |",
        "|---" * 6 + "|", *levels, "",
        f"## Frame time against the number of lights ({w} x {h})", "",
        "The same view, nearest texels, 1 to 8 directional lights summed in the mesh "
        "shader's light loop (each light one model call); the last column is the added "
        "time per light.", "",
        "| model | " + " | ".join(f"{n} light{'s' if n > 1 else ''} ms" for n in LIGHT_COUNTS)
        + " | ms per added light |", "|---" * (len(LIGHT_COUNTS) + 2) + "|", *lights, ""]
