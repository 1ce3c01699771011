import numpy as np
import pytest

from btfcl.core.directions import ubo2014
from btfcl.core.errors import FormatError
from btfcl.io import open_btf
from btfcl.io.ubo_btf import DRR_EPS, YUV_TO_RGB, read_ubo_btf
from tests.ubo_btf_writer import dfmf_body, fmf_body, pvf_body, write_btf

V, L, H, W, K = 4, 5, 3, 6, 3


def sampling(rng):
    views = np.radians(np.stack([rng.uniform(0, 80, V), rng.uniform(0, 360, V)], axis=1))
    lights = np.radians(np.stack([rng.uniform(0, 80, L), rng.uniform(0, 360, L)], axis=1))
    return views.astype(np.float32), lights.astype(np.float32)


def halves(a):
    return a.astype(np.float16).astype(np.float64)


def test_dfmf_rgb_values_directions_and_shape(rng, tmp_path):
    views, lights = sampling(rng)
    factors = [(rng.normal(size=(V * L, K)), rng.normal(size=(H * W, K))) for _ in range(3)]
    path = tmp_path / "m.btf"
    write_btf(path, "!DFMF08FCR", views, lights, W, H, dfmf_body(factors))
    btf = open_btf(path)
    assert btf.shape == (V, L, H, W, 3)
    np.testing.assert_allclose(np.radians(btf.views.theta_deg), views[:, 0], atol=1e-6)
    np.testing.assert_allclose(np.radians(btf.lights.phi_deg) % (2 * np.pi),
                               lights[:, 1] % (2 * np.pi), atol=1e-5)
    expected = np.stack([halves(u) @ halves(s).T for u, s in factors], axis=-1)
    expected = expected.reshape(V, L, H, W, 3)   # row = v * L + l, column = y * W + x
    np.testing.assert_allclose(btf.to_array(), expected, rtol=1e-5, atol=1e-5)
    tile = btf.read(slice(1, 3), slice(2, 5))
    np.testing.assert_allclose(tile, expected[:, :, 1:3, 2:5], rtol=1e-5, atol=1e-5)
    assert btf.provenance["signature"] == "!DFMF08FCR"


def test_dfmf_log_luminance_colour_model_and_cosine_flag(rng, tmp_path):
    views, lights = sampling(rng)
    factors = [(rng.normal(size=(V * L, K)) * 0.3, rng.normal(size=(H * W, K)) * 0.3)
               for _ in range(3)]
    path = tmp_path / "log.btf"
    write_btf(path, "!DFMF08FCR", views, lights, W, H, dfmf_body(factors, color_model=11),
              cosine=False)
    c = np.stack([halves(u) @ halves(s).T for u, s in factors], axis=-1)
    y = np.exp(c[..., 0]) - DRR_EPS
    yuv = np.stack([y, c[..., 1] * (y + DRR_EPS), c[..., 2] * (y + DRR_EPS)], axis=-1)
    rgb = np.einsum("ij,...j->...i", YUV_TO_RGB, yuv).reshape(V, L, H, W, 3)
    rgb *= np.cos(lights[:, 0].astype(np.float64))[None, :, None, None, None]
    np.testing.assert_allclose(read_ubo_btf(path).to_array(), rgb, rtol=1e-5, atol=1e-6)


def test_dfmf_transposed_factors_are_recognised(rng, tmp_path):
    views, lights = sampling(rng)
    factors = [(rng.normal(size=(V * L, K)), rng.normal(size=(H * W, K))) for _ in range(3)]
    swapped = [(s, u) for u, s in factors]
    path = tmp_path / "t.btf"
    write_btf(path, "!DFMF08FCR", views, lights, W, H, dfmf_body(swapped))
    expected = np.stack([halves(u) @ halves(s).T for u, s in factors], axis=-1)
    np.testing.assert_allclose(read_ubo_btf(path).to_array(), expected.reshape(V, L, H, W, 3),
                               rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("signature", ["!FMF12FCER", "!FMF06FC", "!FMF06FCR"])
def test_fmf_values(rng, tmp_path, signature):
    views, lights = sampling(rng)
    u, sxv = rng.normal(size=(V * L * 3, K)) * 0.2, rng.normal(size=(H * W, K)) * 0.2
    extended = signature == "!FMF12FCER"
    body = fmf_body(u, sxv, drr_method=1 if extended else 0,
                    header_version=2 if extended else None)
    path = tmp_path / "f.btf"
    write_btf(path, signature, views, lights, W, H, body)
    values = (u.astype(np.float32).astype(np.float64)
              @ sxv.astype(np.float32).astype(np.float64).T)      # (V*L*3, texels)
    if extended:
        values = np.exp(values) - DRR_EPS
    expected = values.reshape(V, L, 3, H, W).transpose(0, 1, 3, 4, 2)
    np.testing.assert_allclose(read_ubo_btf(path).to_array(), expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("light_fields", [True, False])
@pytest.mark.parametrize("signature", ["!PVF06FC", "!PVF06FCR"])
def test_pvf_values_in_both_orientations(rng, tmp_path, signature, light_fields):
    views, lights = sampling(rng)
    blocks, expected = [], np.empty((V, L, H, W, 3))
    for v in range(V):
        if light_fields:   # dimension: channel + 3 * light; weights per texel
            d, n = 3 * L, H * W
        else:              # dimension: channel + 3 * texel; weights per light
            d, n = 3 * H * W, L
        mean, comps, weights = rng.normal(size=d), rng.normal(size=(d, K)), rng.normal(size=(n, K))
        blocks.append((mean, comps, weights))
        x = mean[:, None] + comps.astype(np.float32).astype(np.float64) @ weights.T
        if light_fields:
            expected[v] = x.reshape(L, 3, H, W).transpose(0, 2, 3, 1)
        else:
            expected[v] = x.reshape(H, W, 3, L).transpose(3, 0, 1, 2)
    path = tmp_path / "p.btf"
    write_btf(path, signature, views, lights, W, H, pvf_body(blocks))
    np.testing.assert_allclose(read_ubo_btf(path).to_array(), expected, rtol=1e-4, atol=1e-5)


def test_full_ubo2014_sampling_is_recognised(rng, tmp_path):
    d = ubo2014()
    angles = np.radians(np.stack([d.theta_deg, d.phi_deg], axis=1)).astype(np.float32)
    factors = [(rng.normal(size=(151 * 151, 2)), rng.normal(size=(4, 2))) for _ in range(3)]
    path = tmp_path / "ubo.btf"
    write_btf(path, "!DFMF08FCR", angles, angles, 2, 2, dfmf_body(factors))
    btf = read_ubo_btf(path)
    assert btf.views.name == btf.lights.name == "ubo2014"
    assert btf.shape == (151, 151, 2, 2, 3)


def valid_file(rng, tmp_path):
    views, lights = sampling(rng)
    factors = [(rng.normal(size=(V * L, K)), rng.normal(size=(H * W, K))) for _ in range(3)]
    return write_btf(tmp_path / "ok.btf", "!DFMF08FCR", views, lights, W, H, dfmf_body(factors))


def test_truncated_files_give_clear_errors(rng, tmp_path):
    blob = valid_file(rng, tmp_path)
    path = tmp_path / "cut.btf"
    for cut in sorted(set(rng.integers(0, len(blob) - 1, 60).tolist()) | {0, 5, 10, 14}):
        path.write_bytes(blob[:cut])
        with pytest.raises(FormatError, match=str(path)):
            read_ubo_btf(path).to_array()


def test_wrong_signature_and_sizes(rng, tmp_path):
    blob = valid_file(rng, tmp_path)
    path = tmp_path / "bad.btf"
    path.write_bytes(b"!XYZ" + blob[4:])
    with pytest.raises(FormatError, match="unknown signature"):
        read_ubo_btf(path)
    views, lights = sampling(rng)
    factors = [(rng.normal(size=(V * L + 1, K)), rng.normal(size=(H * W, K))) for _ in range(3)]
    write_btf(path, "!DFMF08FCR", views, lights, W, H, dfmf_body(factors))
    with pytest.raises(FormatError, match="channel 0 factors have 21 and 18 rows"):
        read_ubo_btf(path)
    write_btf(path, "!DFMF08FCR", views, lights, W, H, dfmf_body(factors[:1] * 3, color_model=7))
    with pytest.raises(FormatError, match="colour model 7 is not supported"):
        read_ubo_btf(path)
    write_btf(path, "!DFMF08FCR", views, lights, W, H, b"", channels=("a", "b", "c", "d"))
    with pytest.raises(FormatError, match="4 channels"):
        read_ubo_btf(path)
    with pytest.raises(FormatError, match="no such file"):
        read_ubo_btf(tmp_path / "missing.btf")
