"""Writes small Bonn ``.btf`` files from known factors, for the reader's tests.

The layout follows the description in ``btfcl/io/ubo_btf.py``; this module is written
separately from the reader so that the tests check the reader against an independent writer.
"""

import struct

import numpy as np


def _pad(text: str, size: int = 80) -> bytes:
    return text.encode("latin-1")[:size].ljust(size, b"\0")


def meta_block(version: int = 4, cosine: bool = True, xml: str = "<btf/>",
               channels=("R", "G", "B")) -> bytes:
    body = _pad("test setup") + _pad("test sensor") + _pad("test light")
    body += struct.pack("<f3f", 10.0, 1.0, 1.0, 1.0)
    if version > 1:
        body += struct.pack("<I", int(cosine))
    if version > 2:
        body += struct.pack("<I", len(xml)) + xml.encode()
    if version > 3:
        body += struct.pack("<I", len(channels))
        for name in channels:
            body += struct.pack("<I", len(name)) + name.encode()
    return struct.pack("<II", 8 + len(body), version) + body


def sampling_block(views_rad: np.ndarray, lights_rad: np.ndarray, width: int, height: int,
                   rotations: int | None = None) -> bytes:
    out = struct.pack("<I", len(views_rad))
    for view in views_rad:
        out += struct.pack("<2f", *view) + struct.pack("<I", len(lights_rad))
        out += np.asarray(lights_rad, "<f4").tobytes()
    out += struct.pack("<II", width, height)
    if rotations is not None:
        matrices = np.tile(np.eye(3, dtype="<f4"), (rotations, 1))
        out += struct.pack("<I", rotations) + matrices.tobytes()
    return out


def factor_block(u: np.ndarray, sxv: np.ndarray, dtype: str = "<f2") -> bytes:
    k = u.shape[1]
    size = np.dtype(dtype).itemsize
    out = struct.pack("<B3I", size, k, u.shape[0], sxv.shape[0])
    out += np.ones(k, dtype).tobytes() + u.astype(dtype).tobytes() + sxv.astype(dtype).tobytes()
    return out


def dfmf_body(factors, color_model: int = 0, mean=(0.0, 0.0, 0.0), matrix=None,
              dtype: str = "<f2") -> bytes:
    matrix = np.eye(3) if matrix is None else np.asarray(matrix)
    out = struct.pack("<Ii3f", max(u.shape[1] for u, _ in factors), color_model, *mean)
    out += matrix.astype("<f4").tobytes()
    return out + b"".join(factor_block(u, sxv, dtype) for u, sxv in factors)


def fmf_body(u, sxv, drr_method: int = 0, header_version: int | None = 2,
             dtype: str = "<f4") -> bytes:
    out = b""
    if header_version is not None:
        out += struct.pack("<B", header_version)
        if header_version >= 1:
            out += struct.pack("<I", drr_method)
        if header_version >= 2:
            out += struct.pack("<II", 2, 3) + np.zeros(6, "<f2").tobytes()
    return out + struct.pack("<I", u.shape[1]) + factor_block(u, sxv, dtype)


def pvf_body(blocks, dtype: str = "<f4") -> bytes:
    """blocks: per view (mean (D,), components (D, k), weights (N, k))."""
    out = struct.pack("<II", blocks[0][1].shape[1], len(blocks))
    size = np.dtype(dtype).itemsize
    for mean, components, weights in blocks:
        k = components.shape[1]
        out += struct.pack("<B3I", size, k, weights.shape[0], components.shape[0])
        out += np.ones(k, dtype).tobytes() + mean.astype(dtype).tobytes()
        out += components.astype(dtype).tobytes() + weights.astype(dtype).tobytes()
    return out


def write_btf(path, signature: str, views_rad, lights_rad, width: int, height: int,
              body: bytes, **meta) -> bytes:
    rotations = 2 if signature.endswith("R") else None
    blob = (signature.encode() + meta_block(**meta)
            + sampling_block(views_rad, lights_rad, width, height, rotations) + body)
    with open(path, "wb") as handle:
        handle.write(blob)
    return blob
