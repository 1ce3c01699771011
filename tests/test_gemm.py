"""OpenCL matrix products against float64 NumPy on awkward shapes."""

import numpy as np
import pytest

from btfcl.compute.gemm import Gemm, nt_reference
from btfcl.core.errors import ShapeError


@pytest.fixture
def gemm(device):
    return Gemm(device)


@pytest.mark.parametrize(("batch", "m", "n", "k"),
                         [(1, 1, 1, 1), (1, 13, 11, 7), (3, 5, 9, 77), (2, 81, 81, 2049),
                          (1, 37, 290, 5000)])
def test_nt_matches_float64(rng, gemm, batch, m, n, k):
    a = rng.normal(size=(batch, m, k)).astype(np.float32)
    b = rng.normal(size=(batch, n, k)).astype(np.float32)
    expected = nt_reference(a, b)
    got = gemm.nt(a, b)
    assert got.dtype == np.float64 and got.shape == (batch, m, n)
    # float32 partial sums over chunks of SPLIT products: error ~ sqrt(k) * 6e-8 * |a||b|
    scale = np.sqrt(k) * np.abs(a).max() * np.abs(b).max()
    np.testing.assert_allclose(got, expected, atol=1e-6 * scale, rtol=0)


def test_gram_without_second_operand(rng, gemm):
    a = rng.normal(size=(2, 17, 3001)).astype(np.float32)
    np.testing.assert_allclose(gemm.nt(a), nt_reference(a, a), rtol=1e-5, atol=1e-3)


def test_two_dimensional_inputs_and_shape_errors(rng, gemm):
    a = rng.normal(size=(4, 6)).astype(np.float32)
    b = rng.normal(size=(5, 6)).astype(np.float32)
    assert gemm.nt(a, b).shape == (1, 4, 5)
    with pytest.raises(ShapeError, match="do not match"):
        gemm.nt(a, b[:, :5])
    with pytest.raises(ShapeError, match=r"\(M, K\) or \(batch, M, K\)"):
        gemm.nt(np.zeros(3), b)


def test_operands_stay_on_the_device_and_offsets_are_64_bit(rng, gemm):
    a = rng.normal(size=(3, 40, 333)).astype(np.float32)
    operand = gemm.upload(a)
    b = rng.normal(size=(3, 5, 333)).astype(np.float32)
    np.testing.assert_allclose(gemm.nt(operand, b), nt_reference(a, b), rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(gemm.nt(operand), nt_reference(a, a), rtol=1e-5, atol=1e-3)


def test_centred_gram(rng, gemm):
    a = rng.normal(3.0, 1.0, size=(3, 9, 1001)).astype(np.float32)
    mean = a.mean(axis=1)
    centred = a - mean[:, None, :]
    np.testing.assert_allclose(gemm.nt(a, offsets=mean), nt_reference(centred, centred),
                               rtol=1e-5, atol=1e-3)
    with pytest.raises(ShapeError, match="offsets of length"):
        gemm.nt(a, offsets=mean[:, :100])
