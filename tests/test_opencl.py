from types import SimpleNamespace

import pyopencl as cl
import pytest

from btfcl.compute import device as opencl
from btfcl.core.errors import DeviceError


def test_default_device_is_pocl_cpu():
    device = opencl.get_device()
    assert "portable computing language" in device.cl_device.platform.name.lower()
    assert device.profile.name == "cpu"
    assert opencl.get_device() is device          # one context per process and device


def test_listing_and_selection_by_index_and_name(monkeypatch):
    devices = opencl.list_devices()
    assert devices and all(d.compute_units >= 1 and d.version.startswith("OpenCL")
                           for d in devices)
    first = devices[0]
    assert opencl.find_cl_device("0").name.strip() == first.name
    assert opencl.find_cl_device(f"{first.platform_index}:{first.device_index}") is not None
    assert opencl.find_cl_device(first.name[:6].upper()).name.strip() == first.name
    monkeypatch.setenv(opencl.DEVICE_ENV, "0")
    assert opencl.selected_index() == 0


def _fake_device(target: str, kind: int, platform: str = "Portable Computing Language"):
    return SimpleNamespace(name=f"pthread-{target}", type=kind, native_vector_width_float=16,
                           version=f"OpenCL 3.0 PoCL HSTR: pthread-x86_64-linux-gnu-{target}",
                           platform=SimpleNamespace(name=platform, version=f"{target} 1.0"))


def test_default_is_the_pocl_that_compiles_for_the_widest_vectors(monkeypatch):
    assert opencl.build_failure(opencl.find_cl_device()) is None
    broken = _fake_device("generic", cl.device_type.CPU)
    avx2 = _fake_device("znver3", cl.device_type.CPU)
    avx512 = _fake_device("skylake-avx512", cl.device_type.CPU)
    gpu = _fake_device("some-gpu", cl.device_type.GPU, platform="Vendor")
    reasons = {broken.name: "error: unknown target CPU 'generic'"}
    monkeypatch.setattr(opencl, "build_failure", lambda device: reasons.get(device.name))
    monkeypatch.setattr(opencl, "_all_devices",
                        lambda: [(0, 0, gpu), (1, 0, broken), (2, 0, avx2), (3, 0, avx512)])
    assert opencl.find_cl_device() is avx512
    monkeypatch.setattr(opencl, "_all_devices", lambda: [(0, 0, avx2), (1, 0, broken)])
    assert opencl.find_cl_device() is avx2
    monkeypatch.setattr(opencl, "_all_devices", lambda: [(0, 0, broken), (1, 0, gpu)])
    assert opencl.find_cl_device() is gpu
    monkeypatch.setattr(opencl, "_all_devices", lambda: [(0, 0, broken)])
    with pytest.raises(DeviceError, match=r"no OpenCL device here compiles kernels: "
                                          r"generic 1.0 / pthread-generic: error: "
                                          r"unknown target CPU 'generic'.*pocl-opencl-icd"):
        opencl.find_cl_device()


@pytest.mark.parametrize(("spec", "message"), [
    ("99", "device index 99 out of range; available: 0:"),
    ("7:3", "no device 7:3"),
    ("no-such-gpu", "no OpenCL device matches 'no-such-gpu'; available: 0:"),
])
def test_bad_device_specs_name_the_choices(spec, message):
    with pytest.raises(DeviceError, match=message):
        opencl.find_cl_device(spec)


def test_missing_platform_says_how_to_install_one(monkeypatch):
    def no_platform():
        raise cl.LogicError("clGetPlatformIDs failed: PLATFORM_NOT_FOUND_KHR")

    monkeypatch.setattr(opencl.cl, "get_platforms", no_platform)
    with pytest.raises(DeviceError, match=r"no OpenCL platform found .*pip install "
                                          r"'pyopencl\[pocl\]'"):
        opencl.list_devices()


def test_programs_build_once_with_headers_and_report_build_logs(tmp_path, monkeypatch):
    (tmp_path / "btfcl_twice.h").write_text("#pragma once\ninline float twice(float x) "
                                            "{ return SCALE * x; }\n")
    (tmp_path / "good.cl").write_text('#include "btfcl_twice.h"\n__kernel void k(__global '
                                      "float *x) { x[0] = twice(x[0]); }\n")
    (tmp_path / "bad.cl").write_text("__kernel void k(__global float *x) { x[0] = y; }\n")
    monkeypatch.setattr(opencl, "kernel_dir", lambda: tmp_path)
    device = opencl.get_device()
    program = device.program("good", {"SCALE": 2.0})
    assert device.program("good", {"SCALE": 2.0}) is program
    assert device.program("good", {"SCALE": 3.0}) is not program
    with pytest.raises(DeviceError, match=r"bad.cl failed to build on .*\n.*undeclared"):
        device.program("bad")
    with pytest.raises(DeviceError, match="no kernel source"):
        device.program("missing")
