"""The one place that creates OpenCL contexts and queues and builds programs.

The default device is PoCL's CPU device (``pyopencl[pocl]`` brings one; Debian's
``pocl-opencl-icd`` another, whose newer LLVM knows newer CPUs): of those that compile
kernels, the one compiling for the widest vector registers.
``--device`` on the command line or the ``BTFCL_DEVICE`` environment variable picks another
one, by flat index (``btfcl devices`` lists them), by ``PLATFORM:DEVICE`` indices, or by a
case-insensitive part of "platform name / device name", optionally followed by ``@cpu`` or
``@gpu``: the launch profile (vector widths, work-group sizes, host buffers) the kernels use
on it, by default the one of the device's type. ``BTFCL_DEVICE=@gpu`` runs the GPU code
paths on PoCL's CPU device, which is how the tests cover them without a GPU.
"""

from __future__ import annotations

import hashlib
import os
import re
import threading
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from functools import cache
from pathlib import Path

import pyopencl as cl

from btfcl.core.errors import DeviceError
from btfcl.core.resources import kernel_dir

DEVICE_ENV = "BTFCL_DEVICE"

INSTALL_HINT = (
    "install an OpenCL driver: `pip install 'pyopencl[pocl]'` brings PoCL's CPU device, "
    "`apt-get install pocl-opencl-icd` installs it system-wide, or install your GPU vendor's "
    "OpenCL runtime"
)


@dataclass(frozen=True)
class DeviceInfo:
    """What ``btfcl devices`` shows of one OpenCL device."""

    index: int
    platform_index: int
    device_index: int
    platform: str
    name: str
    kind: str
    version: str
    compute_units: int
    global_memory_bytes: int
    fp64: bool
    fp16: bool

    @property
    def label(self) -> str:
        return f"{self.platform} / {self.name}"


@dataclass(frozen=True)
class LaunchProfile:
    """How the kernels are launched on a kind of device.

    ``lm_width``, ``lane_width`` and ``gemm_width`` are the lanes per work-item (btfcl_vector.h's
    VW) of the Levenberg-Marquardt kernels, of the per-texel lobe and PCA kernels and of the
    matrix product; ``lm_stage`` the samples whose Jacobian rows the LM normal equations
    stage before adding them to J^T J (lm.h's STAGE); ``group`` the work-items per
    work-group along the first axis (the other axes take 1) of those kernels,
    ``scalar_group`` that of the kernels with one problem per work-item (LPCA assignment,
    synthesis; None: the driver's choice); ``host_pointer``: buffers use host arrays in place
    (USE_HOST_PTR) where a kernel only reads them.
    """

    name: str
    lm_width: int
    lane_width: int
    gemm_width: int
    lm_stage: int
    group: int
    scalar_group: int | None
    host_pointer: bool


PROFILES = {
    # CPUs: each work-item computes a vector of problems (PoCL does not vectorise loops
    # across work-items), one work-item per group keeps PoCL's per-group stack small; the
    # LM and lobe widths drop to the compiled vector registers' lanes (compiled_float_lanes;
    # on AVX-512 the lobe kernels ran 1.8-2.2x faster with 16 lanes than with 8); J^T J's
    # sums outnumber the vector registers, so the normal equations stage 4 samples' rows
    # (2-lobe LAF's normal equations 1.2-1.3x faster than per sample, the same sums)
    "cpu": LaunchProfile("cpu", lm_width=16, lane_width=16, gemm_width=8, lm_stage=4, group=1,
                         scalar_group=None, host_pointer=True),
    # GPUs: a scalar work-item per problem, 64 to a group (two warps, one wavefront), which
    # holds J^T J's sums in its registers
    "gpu": LaunchProfile("gpu", lm_width=1, lane_width=1, gemm_width=4, lm_stage=1, group=64,
                         scalar_group=64, host_pointer=False),
}


# CPUs PoCL compiles for with 512-bit vector registers (the "cpu" part of its HSTR)
AVX512_CPUS = re.compile(r"avx512|knl|knm|cannonlake|icelake|tigerlake|cooperlake|cascadelake|"
                         r"sapphirerapids|graniterapids|emeraldrapids|alderlake-avx512|"
                         r"rocketlake|znver[4-9]")


def compiled_float_lanes(device: cl.Device) -> int:
    """Float lanes of the vector registers a CPU device's kernels are compiled for.

    PoCL names its target CPU in the device version (``HSTR: pthread-<triple>-<cpu>``), which
    may lack vector units the host has: its LLVM may not know the host, and then compiles for
    an older relative (an AVX-512 host taken as ``znver3``, an AVX2 target). Wider vectors
    than the target has are split by the compiler, and LLVM 14 crashes on 16-lane compares
    split that way, so the "cpu" profile's Levenberg-Marquardt and lobe widths follow this.
    """
    native = int(device.native_vector_width_float)
    target = re.search(r"HSTR: \S*-(\S+)", device.version)
    if target is None:
        return native
    return min(native, 16 if AVX512_CPUS.search(target.group(1)) else 8)


def split_profile(spec: str | None) -> tuple[str | None, str | None]:
    """A device spec without its ``@profile`` suffix, and the profile's name (None: none).

    Raises
    ------
    DeviceError
        The suffix names no profile.
    """
    if spec is None or "@" not in spec:
        return spec, None
    device, profile = (part.strip() for part in spec.rsplit("@", 1))
    if profile.lower() not in PROFILES:
        raise DeviceError(f"unknown launch profile {profile!r} in device {spec!r}; "
                          f"choose @{' or @'.join(PROFILES)}")
    return device or None, profile.lower()


def resolve_spec(spec: str | None) -> tuple[str | None, str | None]:
    """The device part and the profile of ``spec``; where ``spec`` is None or names only a
    profile (``"@gpu"``), the device part of ``$BTFCL_DEVICE``."""
    env_device, env_profile = split_profile(os.environ.get(DEVICE_ENV) or None)
    if spec is None:
        return env_device, env_profile
    device, profile = split_profile(spec)
    return (env_device if device is None else device), profile


def _platforms() -> list[cl.Platform]:
    try:
        platforms = cl.get_platforms()
    except cl.Error as error:
        raise DeviceError(f"no OpenCL platform found ({error}); {INSTALL_HINT}") from None
    if not platforms:
        raise DeviceError(f"no OpenCL platform found; {INSTALL_HINT}")
    return platforms


def _all_devices() -> list[tuple[int, int, cl.Device]]:
    found = []
    for p_index, platform in enumerate(_platforms()):
        try:
            devices = platform.get_devices()
        except cl.Error:
            continue
        found.extend((p_index, d_index, device) for d_index, device in enumerate(devices))
    if not found:
        raise DeviceError(f"OpenCL platforms exist but none has a device; {INSTALL_HINT}")
    return found


def _describe(index: int, p_index: int, d_index: int, device: cl.Device) -> DeviceInfo:
    extensions = device.extensions.split()
    return DeviceInfo(
        index=index,
        platform_index=p_index,
        device_index=d_index,
        platform=device.platform.name.strip(),
        name=device.name.strip(),
        kind=cl.device_type.to_string(device.type),
        version=device.version.strip(),
        compute_units=int(device.max_compute_units),
        global_memory_bytes=int(device.global_mem_size),
        fp64="cl_khr_fp64" in extensions or bool(device.double_fp_config),
        fp16="cl_khr_fp16" in extensions,
    )


def list_devices() -> list[DeviceInfo]:
    """Every OpenCL device on every platform, in the order ``--device N`` counts them."""
    return [_describe(i, p, d, dev) for i, (p, d, dev) in enumerate(_all_devices())]


def _is_pocl_cpu(device: cl.Device) -> bool:
    return "portable computing language" in device.platform.name.lower() and bool(
        device.type & cl.device_type.CPU
    )


PROBE_KERNEL = "__kernel void probe(__global float *x) { x[get_global_id(0)] = 1.0f; }"


def _build_error(program: cl.Program, device: cl.Device, options: list[str]) -> str | None:
    """Build ``program`` for ``device`` with ``options``; None where it builds, else the
    compiler's log (the OpenCL error where there is none)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", cl.CompilerWarning)
            program.build(options=options)
    except cl.Error as error:
        try:
            log = program.get_build_info(device, cl.program_build_info.LOG).strip()
        except cl.Error:
            log = ""
        return log or str(error)
    return None


@cache
def build_failure(device: cl.Device) -> str | None:
    """Why ``device``'s compiler cannot build a one-line kernel, or None where it can.

    A PoCL whose LLVM does not know the host CPU (a CPU newer than that LLVM) names it
    "generic" and then fails to compile anything ("unknown target CPU 'generic'").
    """
    try:
        program = cl.Program(cl.Context([device]), PROBE_KERNEL)
    except cl.Error as error:                  # no context on the device
        failure = str(error)
    else:
        failure = _build_error(program, device, ["-w"])
    return None if failure is None else " ".join(failure.split())[:300]


def _default_device(devices: list[tuple[int, int, cl.Device]]) -> cl.Device:
    """The PoCL CPU device that compiles kernels for the widest vector registers (the first
    of those), else the first other device. Two PoCLs on one machine may have LLVMs of
    different ages: the older may compile for an older relative of the CPU (AVX2 on an
    AVX-512 CPU) or for none."""
    failures, working = [], []
    for _, _, device in devices:
        if _is_pocl_cpu(device):
            reason = build_failure(device)
            if reason is None:
                working.append(device)
            else:
                failures.append(f"{device.platform.version.strip()} / "
                                f"{device.name.strip()}: {reason}")
    if working:
        return max(working, key=compiled_float_lanes)        # max keeps the first of ties
    others = [device for _, _, device in devices if not _is_pocl_cpu(device)]
    if others:
        return others[0]
    raise DeviceError(
        "no OpenCL device here compiles kernels: " + "; ".join(failures)
        + ". A PoCL whose LLVM predates this CPU cannot compile for it: `apt-get install "
        "pocl-opencl-icd` adds the system's PoCL (btfcl then takes one that works), "
        "or pick a device with --device / BTFCL_DEVICE"
    )


def find_cl_device(spec: str | None = None) -> cl.Device:
    """The device named by ``spec``, else by ``$BTFCL_DEVICE``, else the PoCL CPU device
    that compiles kernels (:func:`build_failure`) for the widest vector registers.

    Parameters
    ----------
    spec : str, optional
        ``"N"`` (flat index), ``"P:D"`` (platform and device index) or a case-insensitive
        substring of "platform / device"; an ``@profile`` suffix is ignored here.
    """
    spec, _ = resolve_spec(spec)
    devices = _all_devices()
    if spec is None:
        return _default_device(devices)
    spec = spec.strip()
    available = "; ".join(
        f"{i}: {d.label}" for i, d in enumerate(list_devices())
    )
    if spec.isdigit():
        index = int(spec)
        if index >= len(devices):
            raise DeviceError(f"device index {index} out of range; available: {available}")
        return devices[index][2]
    if ":" in spec and all(part.isdigit() for part in spec.split(":", 1)):
        p_index, d_index = (int(part) for part in spec.split(":", 1))
        for p, d, device in devices:
            if (p, d) == (p_index, d_index):
                return device
        raise DeviceError(f"no device {spec} (platform:device); available: {available}")
    needle = spec.lower()
    for _, _, device in devices:
        if needle in f"{device.platform.name} / {device.name}".lower():
            return device
    raise DeviceError(f"no OpenCL device matches {spec!r}; available: {available}")


def selected_index(spec: str | None = None) -> int:
    """Flat index (as in :func:`list_devices`) of the device ``spec`` selects."""
    chosen = find_cl_device(spec)
    return next(i for i, (_, _, device) in enumerate(_all_devices()) if device == chosen)


@cache
def _source_digest(directory: Path) -> str:
    """Hash of every kernel source and header, so an edited header rebuilds its users."""
    digest = hashlib.sha256()
    for path in sorted(directory.glob("*")):
        if path.suffix in (".cl", ".h"):
            digest.update(path.name.encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def _define_options(defines: Mapping[str, object]) -> list[str]:
    options = []
    for key, value in sorted(defines.items()):
        if isinstance(value, bool):
            value = int(value)
        if isinstance(value, float):
            value = f"{value!r}f"
        options.append(f"-D{key}={value}")
    return options


@dataclass
class Device:
    """An OpenCL device with its context, an in-order queue and the programs built for it:
    what every kernel launch needs (the ``device=`` argument of the fitters)."""

    cl_device: cl.Device
    context: cl.Context
    queue: cl.CommandQueue
    profile: LaunchProfile
    _programs: dict = field(default_factory=dict, repr=False)
    _building: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @property
    def info(self) -> DeviceInfo:
        return _describe(-1, -1, -1, self.cl_device)

    def launch(self, kernel: cl.Kernel, extent: tuple[int, ...], *args,
               scalar: bool = False, group: int | None = None) -> cl.Event:
        """Enqueue ``kernel`` over ``extent`` work-items in work-groups of the profile's
        ``group`` (``scalar_group`` for a ``scalar`` kernel), or of ``group`` where given,
        along the first axis, that axis rounded up to whole groups: every kernel returns
        early past its own bounds. (A kernel launched over ever-changing extents takes a
        ``group``: PoCL compiles a kernel anew for each work-group size it chooses.)"""
        size = group or (self.profile.scalar_group if scalar else self.profile.group)
        if size is None:
            return kernel(self.queue, extent, None, *args)
        first = -(-extent[0] // size) * size
        return kernel(self.queue, (first, *extent[1:]), (size,) + (1,) * (len(extent) - 1),
                      *args)

    def program(self, name: str, defines: Mapping[str, object] | None = None) -> cl.Program:
        """Build ``kernels/<name>.cl`` with ``-D`` options, once per process and option set.

        Raises
        ------
        DeviceError
            The kernel does not compile; the message carries the compiler's build log.
        """
        with self._building:         # threads that need one program build it once
            return self._program(name, dict(defines or {}))

    def _program(self, name: str, defines: dict[str, object]) -> cl.Program:
        key = (name, tuple(sorted((k, repr(v)) for k, v in defines.items())),
               _source_digest(kernel_dir()))
        if key in self._programs:
            return self._programs[key]
        path = kernel_dir() / f"{name}.cl"
        if not path.is_file():
            raise DeviceError(f"no kernel source {path}")
        # -w: PoCL prints its compiler warnings (vector ABI notes) to stderr otherwise
        options = ["-I", str(kernel_dir()), "-cl-std=CL1.2", "-w", *_define_options(defines)]
        program = cl.Program(self.context, path.read_text())
        log = _build_error(program, self.cl_device, options)
        if log is not None:
            raise DeviceError(f"kernel {path.name} failed to build on {self.info.label} "
                              f"with options {' '.join(options[3:])}:\n{log}")
        self._programs[key] = program
        return program


@cache
def _device_for(device_key: tuple[str, str, int], profile: str) -> Device:
    for _, _, device in _all_devices():
        if (device.platform.name, device.name, device.int_ptr) == device_key:
            context = cl.Context([device])
            chosen = PROFILES[profile]
            if profile == "cpu":
                lanes = max(4, compiled_float_lanes(device))
                chosen = replace(chosen, lm_width=min(chosen.lm_width, lanes),
                                 lane_width=min(chosen.lane_width, lanes))
            return Device(device, context, cl.CommandQueue(context), chosen)
    raise DeviceError(f"device {device_key[1]} disappeared")  # pragma: no cover


def get_device(spec: str | None = None) -> Device:
    """The shared :class:`Device` (context, queue, program cache, launch profile) that
    ``spec`` (or ``$BTFCL_DEVICE``) selects."""
    chosen = find_cl_device(spec)
    _, profile = resolve_spec(spec)
    profile = profile or ("cpu" if chosen.type & cl.device_type.CPU else "gpu")
    return _device_for((chosen.platform.name, chosen.name, chosen.int_ptr), profile)
