"""Run the ``btfcl`` command line in this process, then write its peak resident memory to
the file named by the first argument.

The peak is ``VmHWM`` from ``/proc/self/status``, which belongs to this program's address
space alone; ``ru_maxrss`` of a child process also counts what the parent had resident when
it forked.
"""

import sys
from pathlib import Path


def peak_resident_bytes() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError("/proc/self/status has no VmHWM line")


def main() -> None:
    report = Path(sys.argv[1])
    sys.argv = ["btfcl", *sys.argv[2:]]
    from btfcl.cli import main as cli

    try:
        cli()
    finally:
        report.write_text(str(peak_resident_bytes()))


if __name__ == "__main__":
    main()
