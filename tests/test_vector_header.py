"""kernels/btfcl_vector.h at every vector width, the scalar one (the GPU profile's) included:
its lane masks and half-float rounding against NumPy."""

import shutil

import numpy as np
import pyopencl as cl
import pytest

from btfcl.compute import device as opencl
from btfcl.core.resources import kernel_dir

ROUND_HALF = """#include "btfcl_vector.h"
__kernel void round_half(__global const float *x, __global float *out) {
    const int i = get_global_id(0) * VW;
    BTFCL_STORE(out, i, btfcl_round_half(BTFCL_LOAD(x, i)));
}
"""


@pytest.mark.parametrize("width", [1, 4, 8, 16])
def test_half_rounding_equals_numpy_at_every_width(rng, tmp_path, monkeypatch, width):
    shutil.copy(kernel_dir() / "btfcl_vector.h", tmp_path)
    (tmp_path / "round_half.cl").write_text(ROUND_HALF)
    monkeypatch.setattr(opencl, "kernel_dir", lambda: tmp_path)
    device = opencl.get_device()
    # half subnormals (below 2^-14), normals, the largest half and the overflow edge
    edges = np.array([0.0, 2.0**-25, 2.0**-24, 3 * 2.0**-25, 2.0**-14, 2.0**-14 * 0.999,
                      1.0, 65504.0, 65519.99, 65520.0, 1e6], np.float32)
    random = (10.0 ** rng.uniform(-9, 5.5, 4096 - 2 * len(edges))
              * rng.choice([-1.0, 1.0], 4096 - 2 * len(edges)))
    x = np.concatenate([edges, -edges, random]).astype(np.float32)
    out = np.empty_like(x)
    mf = cl.mem_flags
    source = cl.Buffer(device.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=x)
    target = cl.Buffer(device.context, mf.WRITE_ONLY, size=out.nbytes)
    kernel = cl.Kernel(device.program("round_half", {"VW": width}), "round_half")
    kernel(device.queue, (len(x) // width,), None, source, target)
    cl.enqueue_copy(device.queue, out, target)
    with np.errstate(over="ignore"):
        expected = x.astype(np.float16).astype(np.float32)
    np.testing.assert_array_equal(out, expected)
