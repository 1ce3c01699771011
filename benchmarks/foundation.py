"""Foundation benchmarks: synthetic rendering, evaluation, storage and interpolation speed."""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from benchmarks import store_read
from benchmarks.common import run_measured, timed
from btfcl.compute.device import get_device
from btfcl.core.ciede2000 import delta_e_2000
from btfcl.core.colorspace import luminance
from btfcl.core.directions import ubo2003, ubo2014
from btfcl.core.metrics import CIEDE_BLOCK
from btfcl.io import open_btf, save_btf
from btfcl.io.store import StoreWriter
from btfcl.synth.materials import material_maps, material_names
from btfcl.synth.render import provenance, render_views, synthesize


def ciede2000_lines(store, pairs: int) -> list[str]:
    """A table row each for ``btfcl eval``'s float32 CIEDE2000 and colour-science's float64
    one, one thread each, on ``pairs`` of the material's colours (brightest luminance about
    1) against the same colours with 2% noise, in eval's blocks; the largest difference."""
    import colour

    rng = np.random.default_rng(0)
    side = min(64, store.height, store.width)
    first = np.asarray(store.read(slice(0, side), slice(0, side)), np.float32).reshape(-1, 3)
    first = first[rng.choice(len(first), min(pairs, len(first)), replace=False)]
    pairs = len(first)
    first /= np.quantile(luminance(first), 0.999)
    second = first * rng.normal(1, 0.02, first.shape).astype(np.float32)
    srgb = colour.RGB_COLOURSPACES["sRGB"]

    def colour_science(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        def lab(rgb: np.ndarray) -> np.ndarray:
            return colour.XYZ_to_Lab(rgb @ srgb.matrix_RGB_to_XYZ.T, illuminant=srgb.whitepoint)

        return colour.delta_E(lab(a), lab(b), method="CIE 2000")

    rows, results, seconds = [], {}, {}
    with threadpool_limits(limits=1, user_api="blas"):
        for name, function in (("btfcl.core.ciede2000, float32", delta_e_2000),
                               ("colour-science `delta_E`, float64", colour_science)):
            function(first[:CIEDE_BLOCK], second[:CIEDE_BLOCK])      # imports and caches
            start = time.perf_counter()
            results[name] = np.concatenate([
                function(first[i:i + CIEDE_BLOCK], second[i:i + CIEDE_BLOCK])
                for i in range(0, pairs, CIEDE_BLOCK)])
            seconds[name] = time.perf_counter() - start
            rows.append(f"| CIEDE2000 of {pairs:.3g} colour pairs, one thread: {name} | "
                        f"{seconds[name]:.2f} | {pairs * 24 / 2**30 / seconds[name]:.2f} |")
    (ours, theirs), (our_s, their_s) = results.values(), seconds.values()
    rows.append(f"| (the two differ by at most {np.abs(ours - theirs).max():.1e} per pair, "
                f"{abs(ours.mean() / theirs.mean() - 1):.1e} in the mean, relative; float32 "
                f"{their_s / our_s:.1f}x faster) | | |")
    return rows


def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines (for a page in the folder ``pages``) of the foundation benchmarks."""
    device = get_device()
    sizes = (32,) if quick else (64, 128, 256)
    d = ubo2003()
    synthesize("stone", 8, device=device)        # build the program outside the timings
    lines = ["## Synthetic rendering (`btfcl synth`), UBO2003 sampling", "",
             "Rendered into a chunked store (streamed view by view, as `btfcl synth -o "
             "X.zarr` does).", "",
             "| material | texels | samples | seconds | samples / s |", "|---|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as scratch:
        for size in sizes:
            for name in (material_names() if size == sizes[0] else ["stone"]):
                path = Path(scratch) / f"{name}{size}.zarr"
                shape = (81, 81, size, size, 3)
                start = time.perf_counter()
                with StoreWriter(path, shape, d, d, provenance=provenance(name, size, 0)) as w:
                    render_views(material_maps(name), size, d, d, w.write_view, device)
                seconds = time.perf_counter() - start
                samples = 81 * 81 * size * size
                lines.append(f"| {name} | {size}² | {samples:.3g} | {seconds:.1f} | "
                             f"{samples / seconds:.3g} |")
        d14 = ubo2014()
        size = sizes[0]
        _, seconds = timed(synthesize, "stone", size, d14, d14, device=device)
        samples = 151 * 151 * size * size
        lines += [f"| stone (UBO2014, 151 x 151) | {size}² | {samples:.3g} | {seconds:.1f} | "
                  f"{samples / seconds:.3g} |", ""]

        size = sizes[-1]
        path = str(Path(scratch) / f"stone{size}.zarr")
        store = open_btf(path)
        lines += [f"## Evaluation and storage ({size}² texels)", "",
                  f"Stone, {size}² texels, UBO2003 ({store.nbytes / 2**30:.2f} GiB as "
                  "float32).", "", "| step | seconds | GiB/s of float32 data |", "|---|---|---|"]
        reads = 1 if quick else store_read.READS
        read_rate = store_read.read_rate(Path(path), reads=reads)
        lines.append(f"| read all tiles from the chunked store (a process reusing freed "
                     f"memory, as `btfcl`) | {store.nbytes / 2**30 / read_rate:.1f} | "
                     f"{read_rate:.2f} |")
        eps_s = run_measured(["eval", path, path, "--no-ciede2000", "--json"]).seconds
        lines.append(f"| `btfcl eval` without CIEDE2000 (reads both; the process) | "
                     f"{eps_s:.1f} | {store.nbytes / 2**30 / eps_s:.2f} |")
        full = run_measured(["eval", path, path, "--json"])
        samples = json.loads(full.stdout)["ciede2000_samples"]
        lines.append(f"| `btfcl eval` with CIEDE2000 on {samples:.3g} samples (the process) "
                     f"| {full.seconds:.1f} | {store.nbytes / 2**30 / full.seconds:.2f} |")
        lines += ciede2000_lines(store, 2**18 if quick else 2**21)
        small = synthesize("stone", sizes[0], device=device)
        _, npz_s = timed(save_btf, small, Path(scratch) / "s.npz")
        _, exr_s = timed(save_btf, small, Path(scratch) / "s_exr", half=True)
        lines += [f"| write {sizes[0]}² as npz | {npz_s:.2f} | "
                  f"{small.nbytes / 2**30 / npz_s:.2f} |",
                  f"| write {sizes[0]}² as an EXR folder (half) | {exr_s:.2f} | "
                  f"{small.nbytes / 2**30 / exr_s:.2f} |", ""]
        lines += store_read.section_lines(store, Path(scratch), reads)

    tri = ubo2014().triangulation
    rng = np.random.default_rng(0)
    queries = 10**5 if quick else 10**6
    q = rng.normal(size=(queries, 3))
    q[:, 2] = np.abs(q[:, 2])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    _, locate_s = timed(tri.vertex_weights, q)
    _, lookup_s = timed(tri.lookup_weights, q)
    lines += ["## Direction interpolation", "",
              f"Barycentric weights for {queries:,} random upper-hemisphere directions in the "
              f"UBO2014 triangulation: exact location {locate_s:.2f} s "
              f"({queries / locate_s:.3g} queries/s), lookup-texture procedure (shared with "
              f"the GLSL runtime) {lookup_s:.2f} s ({queries / lookup_s:.3g} queries/s).", ""]
    return lines
