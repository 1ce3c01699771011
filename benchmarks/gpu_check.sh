#!/usr/bin/env bash
# The GPU check: every kernel's and the GLSL runtime's tests on the GPU (under both launch
# profiles), then the headline fits and frame times in one table (benchmarks/gpu_check.py).
# A few minutes on a GPU machine; BTFCL_DEVICE picks the device, else the first OpenCL GPU.
#
#     bash benchmarks/gpu_check.sh
set -euo pipefail
cd "$(dirname "$0")/.."
make --no-print-directory .venv/.installed-test
python=.venv/bin/python
if [ -z "${BTFCL_DEVICE:-}" ]; then
    BTFCL_DEVICE=$("$python" -c 'from benchmarks.gpu_check import gpu_spec; print(gpu_spec(None))')
fi
export BTFCL_DEVICE
echo "== kernel and runtime tests on device $BTFCL_DEVICE"
"$python" -m pytest -q -p no:cacheprovider tests/test_vector_header.py tests/test_gemm.py \
    tests/test_lm.py tests/test_launch_profiles.py tests/test_runtime.py tests/test_levels.py \
    tests/test_pca.py::test_projection_kernel_matches_numpy_including_half_rounding \
    tests/test_lpca.py::test_assignment_kernel_matches_float64 \
    tests/test_lobe_models.py::test_moment_and_error_kernels_match_numpy \
    tests/test_synth.py::test_kernel_matches_the_float64_reference
echo "== headline fits"
"$python" -m benchmarks.gpu_check
