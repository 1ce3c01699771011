"""Locations of the files that ship with the package: OpenCL kernels and GLSL snippets.

In a wheel they live inside the package (``btfcl/kernels``, ``btfcl/runtime_glsl``); in a
source checkout or an editable install they are the top-level folders of the repository.
"""

from functools import cache
from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parents[1]


def _data_dir(name: str) -> Path:
    for candidate in (_PACKAGE_DIR / name, _PACKAGE_DIR.parent / name):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(
        f"btfcl's {name}/ folder is missing: looked in {_PACKAGE_DIR / name} and "
        f"{_PACKAGE_DIR.parent / name}; reinstall the package"
    )


@cache
def kernel_dir() -> Path:
    """Folder of the OpenCL C sources and their shared ``btfcl_*.h`` headers."""
    return _data_dir("kernels")


@cache
def glsl_dir() -> Path:
    """Folder of the GLSL runtime snippets."""
    return _data_dir("runtime_glsl")
