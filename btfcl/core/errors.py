"""Exception types raised for bad input, missing devices and failed kernel builds."""

import zipfile
import zlib


class BtfclError(Exception):
    """Base class of every error btfcl raises on purpose; the CLI prints its message."""


class FormatError(BtfclError):
    """A file is truncated, corrupted, of an unknown version, or inconsistent with itself."""


class DirectionError(BtfclError):
    """A direction is outside the hemisphere, duplicated, or not in the expected set."""


class ShapeError(BtfclError):
    """Arrays or materials whose shapes do not agree."""


class DeviceError(BtfclError):
    """No OpenCL platform, no matching device, or a kernel that does not build."""


# What the standard library's zip, zlib and text decoding raise on damaged files (zipfile
# raises RuntimeError for a member flagged as encrypted); readers turn these into FormatError
# naming the file.
DAMAGED_FILE_ERRORS = (OSError, EOFError, ValueError, KeyError, NotImplementedError,
                       RuntimeError, zipfile.BadZipFile, zlib.error)
