import numpy as np
import pytest
from PIL import Image

from btfcl import Btf
from btfcl.cli.preview import (
    auto_exposure,
    direction_index,
    save_contact_sheet,
    save_error_map,
    tonemap,
)
from btfcl.cli.summary import describe, format_description
from btfcl.core.colorspace import linear_to_srgb, srgb_to_linear
from btfcl.core.errors import BtfclError, DirectionError
from tests.conftest import random_btf


def test_srgb_round_trip_and_reference_values(rng):
    x = rng.uniform(0, 1, 1000)
    np.testing.assert_allclose(srgb_to_linear(linear_to_srgb(x)), x, atol=1e-12)
    assert srgb_to_linear(np.array([0.5]))[0] == pytest.approx(0.214041, abs=1e-6)
    assert linear_to_srgb(np.array([0.0031308]))[0] == pytest.approx(0.04045, abs=1e-5)


def test_tonemap_and_exposure(rng):
    image = rng.uniform(0, 4, (5, 6, 3))
    exposure = auto_exposure([image])
    y = image @ np.array([0.2126, 0.7152, 0.0722])
    assert np.quantile(y * exposure, 0.99) == pytest.approx(0.8)
    mapped = tonemap(image, exposure)
    assert mapped.dtype == np.uint8 and mapped.shape == (5, 6, 3)
    assert auto_exposure([np.zeros((2, 2, 3))]) == 1.0


def test_direction_index(rng):
    btf = random_btf(rng)
    assert direction_index("2", btf.views, "view") == 2
    theta, phi = btf.views.theta_deg[3], btf.views.phi_deg[3]
    assert direction_index(f"{theta},{phi}", btf.views, "view") == 3
    with pytest.raises(DirectionError, match="view index 9 out of range"):
        direction_index("9", btf.views, "view")
    with pytest.raises(DirectionError, match="give an index or 'theta,phi'"):
        direction_index("north", btf.views, "view")


def test_images_and_sheets(rng, tmp_path):
    btf = random_btf(rng, 6, 7, 8, 9)
    np.testing.assert_array_equal(btf.image(2, 3), btf.to_array()[2, 3])
    save_contact_sheet(btf, tmp_path / "sheet.png", pairs=[(0, 1), (2, 3), (4, 5)], columns=2)
    assert Image.open(tmp_path / "sheet.png").format == "PNG"
    save_error_map(rng.uniform(0, 1, (8, 9)), tmp_path / "e.png")
    save_error_map(rng.uniform(0, 1, (8, 9)), tmp_path / "e.exr")
    assert {p.name for p in tmp_path.iterdir()} == {"sheet.png", "e.png", "e.exr"}
    with pytest.raises(BtfclError, match=r"\.png, \.exr or \.npy"):
        save_error_map(np.zeros((2, 2)), tmp_path / "e.jpg")


def test_describe_counts_values_and_non_finite(rng):
    btf = random_btf(rng, 3, 4, 5, 6)
    data = btf.to_array()
    data[0, 0, 0, 0, 0] = np.nan
    info = describe(Btf.from_array(data, btf.views, btf.lights))
    finite = np.where(np.isfinite(data), data, np.nan).reshape(-1, 3).astype(np.float64)
    np.testing.assert_allclose(info["values"]["max_rgb"], np.nanmax(finite, axis=0))
    np.testing.assert_allclose(info["values"]["mean_rgb"], np.nanmean(finite, axis=0))
    assert info["values"]["nonfinite"] == 1
    text = format_description(info)
    assert "NON-FINITE  1 values" in text and "6 x 5" in text
