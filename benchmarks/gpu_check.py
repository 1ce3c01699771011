"""The headline fits and the GLSL runtime on a GPU, in one table: the 128² stone (UBO2003)
synthesised on the GPU, each model fitted at the paper's settings on it (seconds and eps),
and each fit's frame time (512², one light) through the OpenGL driver moderngl finds.

    bash benchmarks/gpu_check.sh                 # the kernels' tests first, then this
    python -m benchmarks.gpu_check [--device SPEC] [--size 128]

Without ``--device`` (or ``$BTFCL_DEVICE``) the first OpenCL GPU is taken.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.common import timed
from btfcl.compute.device import DEVICE_ENV, get_device, list_devices
from btfcl.core.directions import ubo2003
from btfcl.glsl.host import RuntimeModel, standalone_context
from btfcl.models import get_spec
from btfcl.models.driver import fit_model
from btfcl.output.model import write_model
from btfcl.synth.render import synthesize

HEADLINE = {"laf": {"lobes": 2}, "slaf": {"lobes": 2}, "rf": {"lobes": 2},
            "pca": {"components": 16}, "lpca": {"clusters": 32, "components": 8}}
VIEW, LIGHT = np.array([0.3, 0.2, 0.93]), np.array([-0.4, 0.1, 0.91])


def gpu_spec(spec: str | None) -> str:
    """``spec``, else ``$BTFCL_DEVICE``, else the flat index of the first OpenCL GPU."""
    spec = spec or os.environ.get(DEVICE_ENV)
    if spec:
        return spec
    devices = list_devices()
    for device in devices:
        if "GPU" in device.kind:
            return str(device.index)
    listing = "; ".join(f"{d.index}: {d.label} [{d.kind}]" for d in devices)
    raise SystemExit(f"no OpenCL GPU found (devices: {listing}); pass --device SPEC")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", help="OpenCL device (btfcl devices); default: a GPU")
    parser.add_argument("--size", type=int, default=128, help="texels per side")
    args = parser.parse_args(argv)
    device = get_device(gpu_spec(args.device))
    ctx = standalone_context()
    print(f"OpenCL: {device.info.label} ({device.info.version}), "
          f"{device.profile.name} launch profile")
    print(f"OpenGL: {ctx.info['GL_RENDERER']} ({ctx.info['GL_VERSION']})\n")
    btf, seconds = timed(synthesize, "stone", args.size, ubo2003(), device=device)
    print("| step | seconds | eps avg | frame ms |\n|---|---|---|---|")
    print(f"| synthesis, stone {args.size}², UBO2003 | {seconds:.2f} | | |")
    with tempfile.TemporaryDirectory() as scratch:
        for model, options in HEADLINE.items():
            output, seconds = timed(fit_model, model, btf, device=device, **options)
            folder = Path(scratch) / model
            write_model(output, folder)
            runtime = RuntimeModel(ctx, folder)
            try:
                frame = runtime.frame_seconds(VIEW / np.linalg.norm(VIEW),
                                              LIGHT / np.linalg.norm(LIGHT))
            finally:
                runtime.release()
            label = get_spec(model).label(output.manifest["parameters"])
            print(f"| fit {label} | {seconds:.2f} | {output.manifest['fit']['eps_avg']:.4f} "
                  f"| {1e3 * frame:.2f} |", flush=True)
    ctx.release()
    return 0


if __name__ == "__main__":
    sys.exit(main())
