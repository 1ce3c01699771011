"""End-to-end demo on built-in synthetic data: synthesize, inspect, fit, evaluate.

Run with ``make demo`` (or ``python examples/demo.py --out demo_out``). It renders the four
synthetic materials on OpenCL and writes their contact sheets, then fits the paper's five
models (LAF, SLAF, RF, PCA, LPCA) to one of them, evaluates each exported model against the
data, and writes a picture comparing data and models for a few (view, light) pairs (like the
paper's figures 5 and 6).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from btfcl.cli.preview import default_pairs, save_comparison, save_contact_sheet
from btfcl.compute.device import get_device
from btfcl.core.metrics import evaluate
from btfcl.glsl.web import export_web
from btfcl.io import save_btf
from btfcl.models import fit_model, load_model
from btfcl.output.model import write_model
from btfcl.synth.materials import material_names
from btfcl.synth.render import synthesize

# the paper's settings; LPCA trains on 2048 texels for at most 15 iterations to keep the demo
# short (btfcl fit's defaults: 8192 texels, 30 iterations)
MODELS = {"LAF (2 lobes)": ("laf", {"lobes": 2}),
          "SLAF (2 lobes)": ("slaf", {"lobes": 2}),
          "RF (2 lobes)": ("rf", {"lobes": 2}),
          "PCA (16)": ("pca", {"components": 16}),
          "LPCA (32 x 8)": ("lpca", {"clusters": 32, "components": 8,
                                     "training_texels": 2048, "iterations": 15})}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("demo_out"))
    parser.add_argument("--size", type=int, default=64, help="texels per side")
    parser.add_argument("--material", default="leather", choices=material_names())
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    device = get_device()
    print(f"OpenCL device: {device.info.label}\n")

    print(f"synthetic materials, {args.size} x {args.size} texels, UBO2003 sampling "
          "(81 views x 81 lights):")
    materials = {}
    for name in material_names():
        start = time.perf_counter()
        materials[name] = synthesize(name, args.size, device=device)
        seconds = time.perf_counter() - start
        save_contact_sheet(materials[name], args.out / f"{name}_sheet.png")
        print(f"  {name:<8} rendered in {seconds:5.1f} s -> {name}_sheet.png")
    data = materials[args.material]
    save_btf(data, args.out / f"{args.material}.zarr")

    print(f"\nmodels of {args.material}:")
    print(f"  {'model':<15} {'eps avg':>9} {'eps min':>9} {'eps max':>9} {'PSNR dB':>8}"
          f" {'values/texel':>13} {'stored MiB':>11} {'fit s':>7}")
    columns = {"data": data}
    folders = {}
    for label, (model, options) in MODELS.items():
        start = time.perf_counter()
        output = fit_model(model, data, device=device, **options)
        seconds = time.perf_counter() - start
        folder = args.out / f"{args.material}_{model}"
        write_model(output, folder)
        folders[folder.name] = folder
        fitted = load_model(folder).btf()
        report = evaluate(fitted, data, ciede2000=False)
        storage = output.manifest["storage"]
        print(f"  {label:<15} {report.eps_avg:>9.5f} {report.eps_min:>9.5f} "
              f"{report.eps_max:>9.5f} {report.psnr_db:>8.2f} "
              f"{storage['paper_values_per_texel']:>13.1f} "
              f"{storage['stored_bytes'] / 2**20:>11.1f} {seconds:>7.1f}")
        columns[label] = fitted
    pairs = default_pairs(data)[1::3]
    save_comparison(columns, pairs, args.out / f"{args.material}_models.png")
    export_web(folders, args.out / "web")
    print(f"\nwritten to {args.out}/: contact sheets, {args.material}.zarr (data), "
          f"{', '.join(f'{name}/' for name in folders)} (fitted models: EXR textures and "
          f"manifest.json), {args.material}_models.png (data and models side by side), "
          "web/ (the models for WebGL2, `btfcl web`)")
    print("eps: the paper's mean RGB error per texel (Meseth et al. 2003); values/texel by "
          "the paper's counting rule (Table 2)")
    print(f"\nsee them in a browser (three.js): `make web`, or `npm ci --prefix examples/web`, "
          f"then `python examples/web/serve.py {args.out}/web` and open the address it prints")


if __name__ == "__main__":
    main()
