"""The one place that creates OpenCL contexts and queues and builds programs.

The default device is PoCL's CPU device (installed by ``pyopencl[pocl]``). ``--device`` on the
command line or the ``BTFCL_DEVICE`` environment variable picks another one, by flat index
(``btfcl devices`` lists them), by ``PLATFORM:DEVICE`` indices, or by a case-insensitive part of
"platform name / device name".
"""

from __future__ import annotations

import hashlib
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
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


def find_cl_device(spec: str | None = None) -> cl.Device:
    """The device named by ``spec``, else by ``$BTFCL_DEVICE``, else PoCL's CPU device.

    Parameters
    ----------
    spec : str, optional
        ``"N"`` (flat index), ``"P:D"`` (platform and device index) or a case-insensitive
        substring of "platform / device".
    """
    spec = spec if spec is not None else os.environ.get(DEVICE_ENV) or None
    devices = _all_devices()
    if spec is None:
        for _, _, device in devices:
            if _is_pocl_cpu(device):
                return device
        return devices[0][2]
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
    _programs: dict = field(default_factory=dict, repr=False)

    @property
    def info(self) -> DeviceInfo:
        return _describe(-1, -1, -1, self.cl_device)

    @property
    def is_cpu(self) -> bool:
        return bool(self.cl_device.type & cl.device_type.CPU)

    def program(self, name: str, defines: Mapping[str, object] | None = None) -> cl.Program:
        """Build ``kernels/<name>.cl`` with ``-D`` options, once per process and option set.

        Raises
        ------
        DeviceError
            The kernel does not compile; the message carries the compiler's build log.
        """
        defines = dict(defines or {})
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
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", cl.CompilerWarning)
                program.build(options=options)
        except cl.Error as error:
            try:
                log = program.get_build_info(self.cl_device, cl.program_build_info.LOG)
            except cl.Error:
                log = str(error)
            raise DeviceError(
                f"kernel {path.name} failed to build on {self.info.label} "
                f"with options {' '.join(options[3:])}:\n{log.strip() or error}"
            ) from None
        self._programs[key] = program
        return program


@cache
def _device_for(device_key: tuple[str, str, int]) -> Device:
    for _, _, device in _all_devices():
        if (device.platform.name, device.name, device.int_ptr) == device_key:
            context = cl.Context([device])
            return Device(device, context, cl.CommandQueue(context))
    raise DeviceError(f"device {device_key[1]} disappeared")  # pragma: no cover


def get_device(spec: str | None = None) -> Device:
    """The shared :class:`Device` (context, queue, program cache) that ``spec`` selects."""
    chosen = find_cl_device(spec)
    return _device_for((chosen.platform.name, chosen.name, chosen.int_ptr))
