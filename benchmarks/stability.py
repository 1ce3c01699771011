"""Numerical stability: where the float32 kernels lose accuracy, measured against float64."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from btfcl.compute.device import get_device
from btfcl.core.directions import ubo2003
from btfcl.core.metrics import evaluate
from btfcl.models import fit_model, load_model, pca_reference
from btfcl.models.lobe_fit import LobeKernels, light_geometry
from btfcl.models.lobes import lobe_sum
from btfcl.output.model import write_model
from btfcl.synth.render import synthesize

EXPONENTS = (1, 10, 100, 1000)
SCALES = (1e-6, 1e-3, 1.0, 1e4)


def _lobe_precision(texels: int) -> list[str]:
    """The lobe error kernel (float32, inline exp2/log2) against float64 NumPy on the model
    values themselves (data 0, no diffuse term), per exponent: relative difference of the
    per-view sums."""
    device = get_device()
    kernels = LobeKernels(device, 1)
    lights = ubo2003()
    geometry = light_geometry(lights)
    rng = np.random.default_rng(0)
    view = lights.vectors[rng.integers(len(lights), size=texels)]          # (n, 3)
    lines = ["## float32 lobe evaluation against float64", "",
             f"One lobe per texel ({texels} texels, the 81 UBO2003 lights, the mirror lobe of "
             "a random measured view, amplitude 1 at its peak): the per-texel sum over lights "
             "of lz S from `kernels/lobes.cl` (float32, inline exp2/log2) against "
             "float64 NumPy. The relative error grows with the exponent n because a base b "
             "rounded by 2^-24 gives b^n off by n 2^-24.", "",
             "| exponent n | median relative error | largest | n 2^-24 |", "|---|---|---|---|"]
    for n in EXPONENTS:
        c = np.concatenate([-view[:, :2], view[:, 2:]], axis=1)            # mirror direction
        lobes = np.concatenate([c, np.full((texels, 1), float(n))], axis=1)  # (n, 4)
        planar = np.zeros((1, len(lights), 3, texels), np.float32)
        zeros, ones = np.zeros((1, 3, texels), np.float32), np.ones((1, 3, texels), np.float32)
        ours, _ = kernels.errors(kernels.upload(planar), lobes.T[None].astype(np.float32),
                                 zeros, ones, geometry)
        lobes64 = lobes.astype(np.float32).astype(np.float64)
        s = lobe_sum(lobes64[:, None, :], lights.vectors)                    # (L, n)
        exact = np.sqrt(3) * (lights.vectors[:, 2:3] * s).sum(0)
        relative = np.abs(ours[0] - exact) / exact
        lines.append(f"| {n} | {np.median(relative):.1e} | {relative.max():.1e} | "
                     f"{n * 2.0**-24:.1e} |")
    return [*lines, ""]


def _scale_invariance(size: int) -> list[str]:
    """eps relative to the value scale for materials scaled over ten decades."""
    lines = ["## Values over ten decades", "",
             f"Stone, {size}² texels, multiplied by each scale. PCA (8 components) against "
             "the float64 SVD of the same data; LAF (2 lobes, 1 start) eps divided by the "
             "scale against the unscaled fit. `--precision auto` keeps half floats only where "
             "they add at most 1% to eps: half floats have 11 significant bits and no normal "
             "numbers below 6.1e-5 or above 65504.", "",
             "| scale | PCA eps / scale | PCA / float64 SVD | PCA textures | LAF eps / scale | "
             "LAF / unscaled | LAF colours |", "|---|---|---|---|---|---|---|"]
    base = synthesize("stone", size)
    data = base.to_array().astype(np.float64)
    unscaled = None
    for scale in sorted(SCALES, key=lambda s: s != 1.0):
        btf = type(base).from_array((data * scale).astype(np.float32), base.views,
                                    base.lights)
        reference = pca_reference.fit(data * scale, 8)
        optimum = np.linalg.norm(pca_reference.reconstruct(*reference, data.shape)
                                 - data * scale, axis=-1).mean()
        linear = fit_model("pca", btf, components=8)
        lobes = fit_model("laf", btf, lobes=2, starts=1)
        with tempfile.TemporaryDirectory() as folder:
            write_model(lobes, Path(folder) / "laf")
            eps = evaluate(load_model(Path(folder) / "laf").btf(), btf,
                           ciede2000=False).eps_avg / scale
        unscaled = eps if scale == 1.0 else unscaled
        p_eps = linear.manifest["fit"]["eps_avg"]
        lines.append(f"| {scale:g} | {p_eps / scale:.5f} | {p_eps / optimum:.4f} | "
                     f"{linear.manifest['fit']['precision']} | {eps:.5f} | "
                     f"{eps / unscaled:.4f} | {lobes.manifest['fit']['precision']} |")
    return [*lines, ""]


def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines (for a page in the folder ``pages``) of the stability measurements."""
    return [*_lobe_precision(1024 if quick else 8192), *_scale_invariance(16 if quick else 32)]
