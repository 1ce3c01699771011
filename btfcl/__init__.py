"""btfcl: fit compact BTF models on OpenCL and render them with a GLSL runtime."""

from btfcl.core.btf import Btf, Tile
from btfcl.core.directions import DirectionSet, ubo2003, ubo2014
from btfcl.core.errors import BtfclError
from btfcl.core.interpolation import Triangulation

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
