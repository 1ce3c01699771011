"""Launch profiles: device specs with ``@cpu`` / ``@gpu``, and every model fitted through the
GPU profile's code paths (scalar work-items, work-groups of 64, copied buffers) on PoCL
agreeing with the CPU profile's fit."""

import numpy as np
import pytest

from btfcl.compute import device as opencl
from btfcl.core.directions import ubo2003
from btfcl.core.errors import DeviceError
from btfcl.models.driver import fit_model
from btfcl.synth.render import synthesize

SETTINGS = {"laf": {"lobes": 2}, "slaf": {"lobes": 2}, "rf": {"lobes": 2},
            "pca": {"components": 4}, "lpca": {"clusters": 4, "components": 3}}


def test_profile_suffixes_choose_the_launch_profile(monkeypatch):
    monkeypatch.delenv(opencl.DEVICE_ENV, raising=False)
    default = opencl.get_device()
    gpu = opencl.get_device("@gpu")
    assert default.profile.name == "cpu" and gpu.profile is opencl.PROFILES["gpu"]
    assert gpu is opencl.get_device(" 0 @GPU") and gpu.cl_device == default.cl_device
    assert opencl.get_device("0@cpu") is default
    monkeypatch.setenv(opencl.DEVICE_ENV, "@gpu")
    assert opencl.get_device() is gpu and opencl.find_cl_device() == default.cl_device
    monkeypatch.setenv(opencl.DEVICE_ENV, "0")     # a bare profile keeps the env's device
    assert opencl.get_device("@gpu") is gpu
    with pytest.raises(DeviceError, match=r"unknown launch profile 'tpu' .* choose @cpu or @gpu"):
        opencl.get_device("0@tpu")


class _FakeDevice:
    def __init__(self, version: str, native: int):
        self.version, self.native_vector_width_float = version, native


@pytest.mark.parametrize(("version", "native", "lanes"), [
    ("OpenCL 3.0 PoCL HSTR: pthread-x86_64-unknown-linux-gnu-znver3", 16, 8),   # AVX-512 host
    ("OpenCL 3.0 PoCL HSTR: pthread-x86_64-unknown-linux-gnu-znver4", 16, 16),
    ("OpenCL 3.0 PoCL HSTR: pthread-x86_64-unknown-linux-gnu-skylake-avx512", 16, 16),
    ("OpenCL 3.0 PoCL HSTR: pthread-x86_64-unknown-linux-gnu-haswell", 8, 8),
    ("OpenCL 3.0 PoCL HSTR: pthread-aarch64-unknown-linux-gnu-neoverse-n1", 4, 4),
    ("OpenCL 3.0 (Build 0)", 16, 16),                     # another vendor: its native width
])
def test_lm_width_follows_the_vector_registers_kernels_are_compiled_for(version, native, lanes):
    assert opencl.compiled_float_lanes(_FakeDevice(version, native)) == lanes


def test_the_cpu_profile_uses_the_compiled_lanes(monkeypatch):
    monkeypatch.delenv(opencl.DEVICE_ENV, raising=False)
    device = opencl.get_device()
    if not device.cl_device.type & opencl.cl.device_type.CPU:
        pytest.skip("the default device is not a CPU")
    lanes = max(4, opencl.compiled_float_lanes(device.cl_device))
    assert device.profile.lm_width == min(opencl.PROFILES["cpu"].lm_width, lanes)
    assert device.profile.lane_width == min(opencl.PROFILES["cpu"].lane_width, lanes)


def test_planar_tiles_are_padded_to_every_profiles_vector_widths():
    from btfcl.models.lobe_fit import PLANAR_WIDTH

    for profile in opencl.PROFILES.values():
        assert PLANAR_WIDTH % profile.lm_width == 0 and PLANAR_WIDTH % profile.lane_width == 0


@pytest.fixture(scope="module")
def material():
    return synthesize("stone", 10, ubo2003(), seed=3)


@pytest.mark.parametrize("model", sorted(SETTINGS))
def test_gpu_profile_fits_equal_the_cpu_profile(material, model):
    fits = {name: fit_model(model, material, precision="float", tile_shape=(4, 10),
                            device=opencl.get_device(f"@{name}"), **SETTINGS[model])
            for name in opencl.PROFILES}
    cpu, gpu = (fits[name].manifest["fit"]["eps_avg"] for name in ("cpu", "gpu"))
    if model in ("pca", "lpca"):
        # the same arithmetic per texel; only the matrix products' summation order differs
        assert gpu == pytest.approx(cpu, rel=1e-4)
        for name, textures in fits["cpu"].textures.items():
            for a, b in zip(textures.arrays, fits["gpu"].textures[name].arrays, strict=True):
                np.testing.assert_allclose(b, a, rtol=1e-3, atol=1e-4 * np.abs(a).max())
    else:
        # scalar and vector float32 code round differently, and a local search amplifies
        # that on a few texels: the fits agree on average and in their solver states
        assert gpu == pytest.approx(cpu, rel=1e-2)
        states = (fits[name].maps["lm_status"] for name in ("cpu", "gpu"))
        assert np.mean(np.equal(*states)) >= 0.9
