"""Helpers shared by the benchmark sections."""

from __future__ import annotations

import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from importlib.metadata import version
from pathlib import Path
from typing import NamedTuple

from btfcl.compute.device import get_device
from btfcl.models import get_spec

# every model's options at the paper's settings (its Table 1)
PAPER_OPTIONS = {"laf": {"lobes": 2}, "slaf": {"lobes": 2}, "rf": {"lobes": 2},
                 "pca": {"components": 16}, "lpca": {"clusters": 32, "components": 8}}


def fit_flags(model: str, options: dict) -> list[str]:
    """The ``btfcl fit`` flags that give ``model`` the ``options`` (flags from its spec)."""
    flags = {option.name: option.flag for option in get_spec(model).options}
    return [f"{flags[name]}={value}" for name, value in options.items()]


def timed(function, *args, **kwargs):
    """(result, seconds) of one call."""
    start = time.perf_counter()
    result = function(*args, **kwargs)
    return result, time.perf_counter() - start


def peak_rss_gib() -> float:
    """Peak resident memory of this process so far."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


class Measured(NamedTuple):
    """A child process's stdout, wall seconds, CPU seconds (user + system) and peak resident
    GiB."""

    stdout: str
    seconds: float
    cpu_seconds: float
    peak_gib: float


def run_measured(arguments: list[str], env: dict[str, str] | None = None,
                 cores: int | None = None) -> Measured:
    """Run ``btfcl ARGUMENTS`` in a child process (``benchmarks.child``), with ``env`` added
    to its environment, on the first ``cores`` of this process's cores (all by default; the
    processes it starts, such as a local cluster's, inherit them), and measure that child
    alone (processes it starts count in its wall time only)."""
    pinned = sorted(os.sched_getaffinity(0))[:cores] if cores else None
    with tempfile.TemporaryDirectory() as scratch:
        report = Path(scratch) / "peak"
        start = time.perf_counter()
        child = subprocess.Popen([sys.executable, "-m", "benchmarks.child", str(report), "-q",
                                  *arguments], stdout=subprocess.PIPE, text=True,
                                 env={**os.environ, **(env or {})},
                                 preexec_fn=None if pinned is None
                                 else lambda: os.sched_setaffinity(0, pinned))
        output = child.stdout.read()
        _, status, usage = os.wait4(child.pid, 0)
        seconds = time.perf_counter() - start
        child.returncode = os.waitstatus_to_exitcode(status)
        if child.returncode:
            raise RuntimeError(f"btfcl {' '.join(arguments)} failed with {child.returncode}")
        peak = int(report.read_text()) / 2**30
    return Measured(output, seconds, usage.ru_utime + usage.ru_stime, peak)


def _processor() -> str:
    """The CPU's model name, with its family and model numbers where /proc/cpuinfo has them
    (a virtual machine's name, "AMD EPYC", may stand for several generations)."""
    fields: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                key, _, value = line.partition(":")
                if not key.strip():
                    break                                  # the first processor's entry
                fields.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    name = fields.get("model name") or platform.processor() or platform.machine()
    if "cpu family" in fields and "model" in fields:
        name += f" (family {fields['cpu family']}, model {fields['model']})"
    return name


def _renderer() -> str:
    from btfcl.glsl.host import standalone_context

    ctx = standalone_context()
    try:
        return f"{ctx.info['GL_RENDERER']} (OpenGL {ctx.info['GL_VERSION']})"
    finally:
        ctx.release()


def _tool_version(command: list[str]) -> str:
    try:
        done = subprocess.run(command, capture_output=True, text=True)
    except OSError:
        return "not installed"
    return (done.stdout or done.stderr).strip().splitlines()[0]


def machine_lines() -> list[str]:
    device = get_device()
    return [
        f"- machine: {_processor()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}",
        f"- OpenCL device: {device.info.label} ({device.info.version})",
        f"- versions: btfcl {version('btfcl')}, numpy {version('numpy')}, "
        f"scipy {version('scipy')}, pyopencl {version('pyopencl')}, zarr {version('zarr')}, "
        f"colour-science {version('colour-science')}, moderngl {version('moderngl')}",
        f"- OpenGL (frame times): {_renderer()}",
        f"- shader compilers: {_tool_version(['glslangValidator', '--version'])}; "
        f"{_tool_version(['spirv-opt', '--version'])}",
    ]
