"""btfcl: fit compact BTF models on OpenCL and render them with a GLSL runtime."""

from btfcl.btf import Btf, Tile
from btfcl.directions import DirectionSet, ubo2003, ubo2014
from btfcl.errors import BtfclError
from btfcl.interpolation import Triangulation

__version__ = "0.1.0"

__all__ = [
    "Btf",
    "BtfclError",
    "DirectionSet",
    "Tile",
    "Triangulation",
    "__version__",
    "ubo2003",
    "ubo2014",
]
