"""Radiance RGBE (``.hdr``) images: reader (flat and run-length encoded) and writer.

Only the standard orientation ``-Y H +X W`` (rows top to bottom) is supported. Values are
divided by the header's ``EXPOSURE`` so that they come back in the units they were written in.
"""

from __future__ import annotations

import re

import numpy as np

from btfcl.core.errors import FormatError

_RESOLUTION = re.compile(rb"^-Y (\d+) \+X (\d+)$")


def _rgbe_to_float(rgbe: np.ndarray) -> np.ndarray:
    """(H, W, 4) uint8 RGBE -> (H, W, 3) float32; a zero exponent byte means black."""
    exponent = rgbe[..., 3].astype(np.int32)
    scale = np.where(exponent > 0, np.ldexp(1.0, exponent - 136), 0.0).astype(np.float32)
    return rgbe[..., :3].astype(np.float32) * scale[..., None]


def _float_to_rgbe(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) float -> (H, W, 4) uint8 RGBE; negative values are clipped to 0."""
    rgb = np.clip(np.asarray(rgb, dtype=np.float64), 0.0, None)
    brightest = rgb.max(axis=-1)
    mantissa, exponent = np.frexp(brightest)
    rgbe = np.zeros((*rgb.shape[:-1], 4), dtype=np.uint8)
    visible = brightest > 1e-38
    scale = np.where(visible, mantissa * 256.0 / np.where(visible, brightest, 1.0), 0.0)
    rgbe[..., :3] = np.clip(rgb * scale[..., None], 0, 255).astype(np.uint8)
    rgbe[..., 3] = np.where(visible, exponent + 128, 0).astype(np.uint8)
    return rgbe


def _decode_rle_scanline(data: memoryview, pos: int, width: int, name: str) -> tuple:
    """Decode one new-style RLE scanline starting after its 4-byte marker."""
    line = np.empty((4, width), dtype=np.uint8)
    for channel in range(4):
        x = 0
        while x < width:
            if pos >= len(data):
                raise FormatError(f"{name}: truncated run-length data")
            count = data[pos]
            pos += 1
            if count > 128:
                count -= 128
                if x + count > width or pos >= len(data):
                    raise FormatError(f"{name}: corrupt run-length data (run past row end)")
                line[channel, x:x + count] = data[pos]
                pos += 1
            else:
                if count == 0 or x + count > width or pos + count > len(data):
                    raise FormatError(f"{name}: corrupt run-length data (bad literal count)")
                line[channel, x:x + count] = np.frombuffer(data[pos:pos + count], np.uint8)
                pos += count
            x += count
    return line.T, pos


def _min_scanline_bytes(width: int) -> int:
    """The fewest bytes a scanline of ``width`` pixels can take: its 4-byte marker and, per
    channel, runs of at most 127 values in 2 bytes each when run-length encoded; 4 bytes a
    pixel when flat (the only form of widths outside 8..32767)."""
    if 8 <= width < 32768:
        return 4 + 4 * 2 * -(-width // 127)
    return 4 * width


def decode_hdr(blob: bytes, name: str = "<hdr>") -> np.ndarray:
    """Decode a Radiance ``.hdr`` file's bytes to a float32 array of shape (H, W, 3)."""
    if not (blob.startswith(b"#?RADIANCE") or blob.startswith(b"#?RGBE")):
        raise FormatError(f"{name}: not a Radiance HDR file (no '#?RADIANCE' signature)")
    header_end = blob.find(b"\n\n")
    if header_end < 0:
        raise FormatError(f"{name}: truncated Radiance header")
    exposure = 1.0
    for line in blob[:header_end].split(b"\n")[1:]:
        if line.startswith(b"FORMAT=") and line.strip() != b"FORMAT=32-bit_rle_rgbe":
            shown = line.decode(errors="replace")
            raise FormatError(f"{name}: unsupported Radiance format {shown}")
        if line.startswith(b"EXPOSURE="):
            try:
                exposure *= float(line[9:])
            except ValueError:
                raise FormatError(f"{name}: bad EXPOSURE line") from None
    size_end = blob.find(b"\n", header_end + 2)
    match = _RESOLUTION.match(blob[header_end + 2:size_end if size_end >= 0 else None].strip())
    if size_end < 0 or match is None:
        raise FormatError(f"{name}: missing or unsupported resolution line (need '-Y H +X W')")
    height, width = int(match.group(1)), int(match.group(2))
    if height == 0 or width == 0:
        raise FormatError(f"{name}: empty image ({width} x {height})")
    data = memoryview(blob)
    pos = size_end + 1
    needed = height * _min_scanline_bytes(width)
    if len(data) - pos < needed:
        raise FormatError(f"{name}: declares {width} x {height} pixels, which take at least "
                          f"{needed} bytes, but only {len(data) - pos} bytes of pixel data "
                          "follow the header (a truncated or corrupt file)")
    rgbe = np.empty((height, width, 4), dtype=np.uint8)
    for row in range(height):
        marker = bytes(data[pos:pos + 4])
        if 8 <= width < 32768 and len(marker) == 4 and marker[:2] == b"\x02\x02" and not (
            marker[2] & 0x80
        ):
            if (marker[2] << 8 | marker[3]) != width:
                raise FormatError(f"{name}: scanline {row} length does not match the width")
            rgbe[row], pos = _decode_rle_scanline(data, pos + 4, width, name)
        else:
            end = pos + 4 * width
            if end > len(data):
                raise FormatError(f"{name}: truncated pixel data at scanline {row} of {height}")
            rgbe[row] = np.frombuffer(data[pos:end], np.uint8).reshape(width, 4)
            pos = end
    return _rgbe_to_float(rgbe) / np.float32(exposure)


def _encode_rle_channel(values: np.ndarray) -> bytes:
    out = bytearray()
    x, n = 0, len(values)
    while x < n:
        run = 1
        while x + run < n and run < 127 and values[x + run] == values[x]:
            run += 1
        if run >= 4:
            out += bytes([128 + run, values[x]])
            x += run
            continue
        start = x
        while x < n and x - start < 128:
            if x + 3 < n and values[x] == values[x + 1] == values[x + 2] == values[x + 3]:
                break
            x += 1
        out += bytes([x - start]) + values[start:x].tobytes()
    return bytes(out)


def encode_hdr(rgb: np.ndarray, rle: bool = True) -> bytes:
    """Encode a float array of shape (H, W, 3) as Radiance ``.hdr`` bytes."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise FormatError(f"an HDR image needs shape (H, W, 3), got {rgb.shape}")
    height, width = rgb.shape[:2]
    rgbe = _float_to_rgbe(rgb)
    out = bytearray(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n")
    out += f"-Y {height} +X {width}\n".encode()
    use_rle = rle and 8 <= width < 32768
    for row in range(height):
        if use_rle:
            out += bytes([2, 2, width >> 8, width & 255])
            for channel in range(4):
                out += _encode_rle_channel(np.ascontiguousarray(rgbe[row, :, channel]))
        else:
            out += rgbe[row].tobytes()
    return bytes(out)
