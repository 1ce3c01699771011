"""The linear models' decoders fill a float32 array (what ``btfcl eval`` reads) in float32:
equal to their float64 values within float32 rounding, and LPCA's ungathered tables (every
measured pair in order) equal to its gathered ones, in float64 and in float32."""

import numpy as np
import pytest

from btfcl.models import fit_model, load_model
from btfcl.output.model import write_model
from tests.conftest import random_btf

OPTIONS = {"pca": {"components": 3}, "lpca": {"clusters": 3, "components": 2,
                                              "training_texels": 40}}


@pytest.mark.parametrize("model", ["pca", "lpca"])
@pytest.mark.parametrize("precision", ["snorm8", "float"])
def test_float32_decode_equals_float64_within_its_rounding(rng, tmp_path, model, precision):
    btf = random_btf(rng, 3, 4, 6, 7)
    write_model(fit_model(model, btf, precision=precision, **OPTIONS[model]), tmp_path / "m")
    decoder = load_model(tmp_path / "m")
    rows, cols = slice(1, 6), slice(0, 7)
    double = decoder.measured(rows, cols)
    single = decoder.measured(rows, cols, np.float32)
    assert double.dtype == np.float64 and single.dtype == np.float32
    # float32 products of C + 1 terms: a few float32 steps of the largest value
    np.testing.assert_allclose(single, double, rtol=0, atol=1e-6 * np.abs(double).max())


def test_lpca_decodes_pairs_in_any_order_as_in_measured_order(rng, tmp_path):
    btf = random_btf(rng, 3, 4, 6, 7)
    write_model(fit_model("lpca", btf, **OPTIONS["lpca"]), tmp_path / "m")
    decoder = load_model(tmp_path / "m")
    rows, cols = slice(0, 6), slice(2, 7)
    measured = decoder.measured(rows, cols).reshape(12, 6, 5, 3)
    order = rng.permutation(12)
    shuffled = decoder.decode(rows, cols, order // 4, order % 4)
    np.testing.assert_allclose(shuffled, measured[order], rtol=1e-12, atol=1e-12)
    single = decoder.decode(rows, cols, order // 4, order % 4,
                            np.empty(shuffled.shape, np.float32))
    np.testing.assert_allclose(single, shuffled, rtol=0, atol=1e-6 * np.abs(shuffled).max())
