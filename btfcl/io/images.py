"""Single images: decode JPEG/PNG (sRGB), Radiance HDR and OpenEXR to linear float RGB."""

from __future__ import annotations

import io
import tempfile
from pathlib import Path

import numpy as np
import OpenEXR
from PIL import Image, UnidentifiedImageError

from btfcl.core.colorspace import SRGB8_TO_LINEAR, srgb_to_linear
from btfcl.core.errors import FormatError
from btfcl.core.precision import data_values
from btfcl.io.radiance import decode_hdr

LDR_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")
HDR_SUFFIXES = (".hdr", ".pic")
EXR_SUFFIXES = (".exr",)
IMAGE_SUFFIXES = LDR_SUFFIXES + HDR_SUFFIXES + EXR_SUFFIXES


def _decode_ldr(blob: bytes, name: str) -> np.ndarray:
    try:
        with Image.open(io.BytesIO(blob)) as image:
            image.load()
            if image.mode in ("I;16", "I;16B", "I"):
                gray = np.asarray(image, dtype=np.float64) / 65535.0
                return np.repeat(srgb_to_linear(gray)[..., None], 3, axis=2).astype(np.float32)
            rgb = np.asarray(image.convert("RGB"))
    except UnidentifiedImageError:
        raise FormatError(f"{name}: cannot decode image (not a readable image file)") from None
    except (OSError, ValueError) as error:
        raise FormatError(f"{name}: cannot decode image ({error})") from None
    return SRGB8_TO_LINEAR[rgb]


def _decode_exr(blob: bytes, name: str) -> np.ndarray:
    with tempfile.NamedTemporaryFile(suffix=".exr") as handle:
        handle.write(blob)
        handle.flush()
        return read_exr(handle.name, name)


def read_exr(path: str | Path, name: str | None = None) -> np.ndarray:
    """RGB channels of an OpenEXR file as float32 of shape (H, W, 3), values as stored."""
    name = name or str(path)
    try:
        with OpenEXR.File(str(path), separate_channels=True) as exr:
            channels = {key: value.pixels for key, value in exr.channels().items()}
    except Exception as error:  # OpenEXR raises plain exceptions for corrupt files
        reason = str(error).replace(str(path), name)
        raise FormatError(f"{name}: cannot read OpenEXR image ({reason})") from None
    missing = [c for c in "RGB" if c not in channels]
    if missing:
        if "Y" in channels:
            return np.repeat(channels["Y"][..., None].astype(np.float32), 3, axis=2)
        raise FormatError(f"{name}: EXR image lacks channel(s) {', '.join(missing)}")
    return np.stack([channels[c] for c in "RGB"], axis=-1).astype(np.float32)


def write_exr(path: str | Path, rgb: np.ndarray, half: bool = False) -> None:
    """Write an (H, W, 3) array as an RGB OpenEXR file (ZIP compression)."""
    rgb = np.ascontiguousarray(data_values(rgb, half, str(path)))
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    channels = {c: np.ascontiguousarray(rgb[..., i]) for i, c in enumerate("RGB")}
    OpenEXR.File(header, channels).write(str(path))


def decode_image(blob: bytes, name: str) -> tuple[np.ndarray, str]:
    """Decode image bytes by file suffix to linear RGB float32 of shape (H, W, 3).

    Returns the image and its encoding: ``"srgb"`` (8-bit data divided by 255 after sRGB
    decoding) or ``"linear"`` (HDR values as stored).
    """
    suffix = Path(name).suffix.lower()
    if suffix in LDR_SUFFIXES:
        return _decode_ldr(blob, name), "srgb"
    if suffix in HDR_SUFFIXES:
        return decode_hdr(blob, name), "linear"
    if suffix in EXR_SUFFIXES:
        return _decode_exr(blob, name), "linear"
    raise FormatError(f"{name}: unsupported image type {suffix!r}")
