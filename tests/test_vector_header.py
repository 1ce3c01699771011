"""kernels/btfcl_vector.h at every vector width, the scalar one (the GPU profile's) included:
its half-float and signed normalised 8-bit rounding against NumPy."""

import shutil

import numpy as np
import pyopencl as cl
import pytest

from btfcl.compute import device as opencl
from btfcl.core.precision import SNORM_MAX, snorm_codes, snorm_multipliers
from btfcl.core.resources import kernel_dir

KERNELS = """#include "btfcl_vector.h"
__kernel void round_half(__global const float *x, __global float *out) {
    const int i = get_global_id(0) * VW;
    BTFCL_STORE(out, i, btfcl_round_half(BTFCL_LOAD(x, i)));
}
__kernel void round_snorm8(__global const float *x, const float multiplier,
                           __global float *out) {
    const int i = get_global_id(0) * VW;
    BTFCL_STORE(out, i, btfcl_round_snorm8(BTFCL_LOAD(x, i), multiplier));
}
"""
WIDTHS = [1, 4, 8, 16]


def run_header_kernel(tmp_path, monkeypatch, name: str, width: int, x: np.ndarray,
                      *scalars) -> np.ndarray:
    """``name`` of KERNELS, built with VW = ``width``, on float32 ``x`` (a multiple of 16
    values) and the float32 ``scalars``: its output."""
    shutil.copy(kernel_dir() / "btfcl_vector.h", tmp_path)
    (tmp_path / "header_test.cl").write_text(KERNELS)
    monkeypatch.setattr(opencl, "kernel_dir", lambda: tmp_path)
    device = opencl.get_device()
    out = np.empty_like(x)
    mf = cl.mem_flags
    source = cl.Buffer(device.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=x)
    target = cl.Buffer(device.context, mf.WRITE_ONLY, size=out.nbytes)
    kernel = cl.Kernel(device.program("header_test", {"VW": width}), name)
    kernel(device.queue, (len(x) // width,), None, source, *map(np.float32, scalars), target)
    cl.enqueue_copy(device.queue, out, target)
    return out


@pytest.mark.parametrize("width", WIDTHS)
def test_half_rounding_equals_numpy_at_every_width(rng, tmp_path, monkeypatch, width):
    # half subnormals (below 2^-14), normals, the largest half and the overflow edge
    edges = np.array([0.0, 2.0**-25, 2.0**-24, 3 * 2.0**-25, 2.0**-14, 2.0**-14 * 0.999,
                      1.0, 65504.0, 65519.99, 65520.0, 1e6], np.float32)
    random = (10.0 ** rng.uniform(-9, 5.5, 4096 - 2 * len(edges))
              * rng.choice([-1.0, 1.0], 4096 - 2 * len(edges)))
    x = np.concatenate([edges, -edges, random]).astype(np.float32)
    out = run_header_kernel(tmp_path, monkeypatch, "round_half", width, x)
    with np.errstate(over="ignore"):
        expected = x.astype(np.float16).astype(np.float32)
    np.testing.assert_array_equal(out, expected)


@pytest.mark.parametrize("width", WIDTHS)
def test_8_bit_codes_equal_snorm_codes_at_every_width(rng, tmp_path, monkeypatch, width):
    """The kernel's codes are snorm_codes' to the bit, half-way cases included: values a
    float64 rounding puts on a tie (k + 1/2 steps of scale / 127), the clamped ones beyond
    the scale, and a scale of 0 (every code 0)."""
    scale = float(10.0 ** rng.uniform(-4, 4))
    ties = (rng.integers(-SNORM_MAX, SNORM_MAX, 2048) + 0.5) * scale / SNORM_MAX
    nearby = ties * (1 + rng.uniform(-1e-7, 1e-7, ties.shape))
    beyond = rng.uniform(1, 3, 16) * scale * rng.choice([-1.0, 1.0], 16)
    x = np.concatenate([ties, nearby, beyond]).astype(np.float32)     # 4112 values
    multiplier = float(snorm_multipliers(scale))
    out = run_header_kernel(tmp_path, monkeypatch, "round_snorm8", width, x, multiplier)
    np.testing.assert_array_equal(np.rint(out * np.float32(multiplier)), snorm_codes(x, scale))
    zero = run_header_kernel(tmp_path, monkeypatch, "round_snorm8", width, x,
                             float(snorm_multipliers(0.0)))
    assert not zero.any() and not snorm_codes(x, 0.0).any()
