"""Helpers shared by the benchmark sections."""

from __future__ import annotations

import os
import platform
import resource
import subprocess
import sys
import time
from importlib.metadata import version

from btfcl.opencl import get_runtime


def timed(function, *args, **kwargs):
    """(result, seconds) of one call."""
    start = time.perf_counter()
    result = function(*args, **kwargs)
    return result, time.perf_counter() - start


def peak_rss_gib() -> float:
    """Peak resident memory of this process so far."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def run_measured(arguments: list[str]) -> tuple[str, float, float]:
    """Run ``python -m btfcl.cli ARGUMENTS`` in a child process: (stdout, wall seconds,
    peak resident GiB of that child alone)."""
    start = time.perf_counter()
    child = subprocess.Popen([sys.executable, "-m", "btfcl.cli", "-q", *arguments],
                             stdout=subprocess.PIPE, text=True)
    output = child.stdout.read()
    _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode:
        raise RuntimeError(f"btfcl {' '.join(arguments)} failed with {child.returncode}")
    return output, time.perf_counter() - start, usage.ru_maxrss / 2**20


def _processor() -> str:
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_lines() -> list[str]:
    runtime = get_runtime()
    return [
        f"- machine: {_processor()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}",
        f"- OpenCL device: {runtime.info.label} ({runtime.info.version})",
        f"- versions: btfcl {version('btfcl')}, numpy {version('numpy')}, "
        f"scipy {version('scipy')}, pyopencl {version('pyopencl')}, zarr {version('zarr')}, "
        f"colour-science {version('colour-science')}",
    ]
