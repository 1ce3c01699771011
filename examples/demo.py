"""End-to-end demo on built-in synthetic data: synthesize, inspect, evaluate.

Run with ``make demo`` (or ``python examples/demo.py --out demo_out``). For each of the four
synthetic materials it renders a BTF on OpenCL, writes a contact sheet, and evaluates two
stand-ins for a compressed model against the data: a half-float copy, and a "flat" BTF that
averages out the view direction (what a view-independent texture would show).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from btfcl import Btf
from btfcl.io import open_btf, save_btf
from btfcl.materials import material_names
from btfcl.metrics import evaluate
from btfcl.opencl import get_runtime
from btfcl.preview import save_contact_sheet, save_error_map
from btfcl.summary import describe
from btfcl.synth import synthesize


def view_averaged(btf: Btf) -> Btf:
    """Every view replaced by the mean over views: a view-independent approximation."""
    data = btf.to_array()
    flat = np.broadcast_to(data.mean(axis=0, keepdims=True), data.shape)
    return Btf.from_array(flat, btf.views, btf.lights)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("demo_out"))
    parser.add_argument("--size", type=int, default=32, help="texels per side")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    runtime = get_runtime()
    print(f"OpenCL device: {runtime.info.label}")
    rows = []
    for name in material_names():
        start = time.perf_counter()
        btf = synthesize(name, args.size, runtime=runtime)
        render_s = time.perf_counter() - start
        save_btf(btf, args.out / f"{name}.zarr", half=True)
        half = open_btf(args.out / f"{name}.zarr")
        save_contact_sheet(btf, args.out / f"{name}_sheet.png")
        values = describe(btf)["values"]
        half_err = evaluate(half, btf)
        flat_err = evaluate(view_averaged(btf), btf)
        save_error_map(flat_err.eps_map, args.out / f"{name}_flat_eps.png",
                       title=f"{name}, view-averaged")
        rows.append((name, render_s, max(values["max_rgb"]), half_err, flat_err))
    print(f"\n{args.size} x {args.size} texels, UBO2003 sampling (81 views x 81 lights)\n")
    print(f"{'material':<9} {'render s':>8} {'max value':>9}   {'half-float eps':>15}"
          f"   {'view-averaged eps avg/max':>26}  {'PSNR dB':>7}  {'dE2000':>6}")
    for name, seconds, peak, half_err, flat_err in rows:
        print(f"{name:<9} {seconds:>8.2f} {peak:>9.3g}   {half_err.eps_avg:>15.2e}   "
              f"{flat_err.eps_avg:>12.4f} / {flat_err.eps_max:<11.4f}  "
              f"{flat_err.psnr_db:>7.2f}  {flat_err.ciede2000_mean:>6.2f}")
    print(f"\nwritten to {args.out}/: <material>.zarr (chunked store, half floats), "
          "<material>_sheet.png (contact sheets), <material>_flat_eps.png (error maps)")


if __name__ == "__main__":
    main()
