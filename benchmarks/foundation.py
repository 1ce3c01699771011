"""Foundation benchmarks: synthetic rendering, evaluation, storage and interpolation speed."""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks import store_read
from benchmarks.common import run_measured, timed
from btfcl.compute.device import get_device
from btfcl.core.directions import ubo2003, ubo2014
from btfcl.io import open_btf, save_btf
from btfcl.io.store import StoreWriter
from btfcl.synth.materials import material_maps, material_names
from btfcl.synth.render import provenance, render_views, synthesize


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
