"""Reader for the University of Bonn binary BTF files (``.btf``, UBO2014 and related).

Supported signatures: ``!DFMF08FCR`` (per-channel factorisations after a colour
decorrelation), ``!FMF12FCER``, ``!FMF06FC``, ``!FMF06FCR`` (one factorisation of all
channels) and ``!PVF06FC``, ``!PVF06FCR`` (one PCA per view). All are little endian. The file
layout, as read here:

- signature; meta block: byte size (counting itself), version, measurement setup, image sensor
  and light source (80 bytes each), pixels per mm (f32), RGB scale (3 f32), then by version:
  cosine flag (u32, version > 1), XML (u32 length + text, version > 2), channel names (u32
  count, then u32 length + text each, version > 3);
- sampling: u32 view count, then per view its (theta, phi) in radians (2 f32), a u32 light
  count and the lights' (theta, phi) pairs; then width and height (u32); signatures ending in
  ``R`` add u32 rotation count and 3x3 f32 matrices;
- factor bodies: matrices are row-major, scalars in half, float or double (size byte 2, 4, 8).

Decoding happens tile by tile: the small factor (over the directions) is kept in memory, the
large one (over the texels) is memory-mapped. A cosine flag of 0 means the data lacks the
light cosine; it is then multiplied in, so values always include it (DESIGN.md).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from btfcl.core.btf import Btf
from btfcl.core.directions import DirectionSet, identify
from btfcl.core.errors import FormatError

SIGNATURES = ("!DFMF08FCR", "!FMF12FCER", "!FMF06FCR", "!PVF06FCR", "!FMF06FC", "!PVF06FC")
SCALAR_TYPES = {2: np.dtype("<f2"), 4: np.dtype("<f4"), 8: np.dtype("<f8")}
DRR_EPS = 1e-5
YUV_TO_RGB = np.array([[1.0, 0.0, 1.13983], [1.0, -0.39465, -0.5806], [1.0, 2.03211, 0.0]])
YCOCG_TO_RGB = np.array([[1.0, 1.0, -1.0], [1.0, 0.0, 1.0], [1.0, -1.0, -1.0]])
COLOR_MODELS = {0: "RGB", 1: "YUV", 3: "PCA", 4: "YCoCg", 9: "Ylog-UV",
                10: "Ylog-Ulog-Vlog", 11: "Ylog-U/Y-V/Y", 12: "log-RGB"}
_LEGACY_PVF_MAGIC = 301074


class _Cursor:
    """Sequential little-endian reads that name the field when the file ends early."""

    def __init__(self, path: Path):
        self.path = path
        self.handle = path.open("rb")
        self.size = path.stat().st_size
        self.pos = 0

    def close(self) -> None:
        self.handle.close()

    def bytes(self, count: int, what: str) -> bytes:
        if count < 0 or self.pos + count > self.size:
            raise FormatError(
                f"{self.path}: truncated while reading {what} (needs {count} bytes at offset "
                f"{self.pos}, file has {self.size})"
            )
        self.handle.seek(self.pos)
        data = self.handle.read(count)
        self.pos += count
        return data

    def unpack(self, fmt: str, what: str):
        values = struct.unpack("<" + fmt, self.bytes(struct.calcsize("<" + fmt), what))
        return values[0] if len(values) == 1 else values

    def array(self, dtype: np.dtype, count: int, what: str) -> np.ndarray:
        return np.frombuffer(self.bytes(count * dtype.itemsize, what), dtype=dtype).copy()

    def skip_matrix(self, dtype: np.dtype, rows: int, cols: int, what: str) -> _Matrix:
        """Note where a row-major matrix lies and step over it without reading it."""
        nbytes = rows * cols * dtype.itemsize
        if self.pos + nbytes > self.size:
            raise FormatError(
                f"{self.path}: truncated in {what} ({rows} x {cols} values of {dtype.itemsize} "
                f"bytes from offset {self.pos}; file has {self.size} bytes)"
            )
        matrix = _Matrix(self.path, self.pos, dtype, rows, cols)
        self.pos += nbytes
        return matrix


@dataclass
class _Matrix:
    """A row-major matrix inside the file, read or memory-mapped on demand."""

    path: Path
    offset: int
    dtype: np.dtype
    rows: int
    cols: int
    _map: np.ndarray | None = field(default=None, repr=False)

    def mapped(self) -> np.ndarray:
        if self._map is None:
            self._map = np.memmap(self.path, dtype=self.dtype, mode="r", offset=self.offset,
                                  shape=(self.rows, self.cols))
        return self._map

    def load(self) -> np.ndarray:
        return np.asarray(self.mapped(), dtype=np.float64)


def _text(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("latin-1").strip()


def _read_meta(cursor: _Cursor) -> dict:
    start = cursor.pos
    size = cursor.unpack("I", "meta block size")
    version = cursor.unpack("I", "meta block version")
    meta = {
        "meta_version": version,
        "measurement_setup": _text(cursor.bytes(80, "measurement setup")),
        "image_sensor": _text(cursor.bytes(80, "image sensor")),
        "light_source": _text(cursor.bytes(80, "light source")),
        "ppmm": cursor.unpack("f", "pixels per mm"),
        "rgb_scale_factor": list(cursor.unpack("3f", "RGB scale factor")),
        "cosine_flag": bool(cursor.unpack("I", "cosine flag")) if version > 1 else False,
        "xml": "",
        "channel_names": ["R", "G", "B"],
    }
    if version > 2:
        length = cursor.unpack("I", "XML length")
        meta["xml"] = cursor.bytes(length, "XML").decode("utf-8", errors="replace")
    if version > 3:
        count = cursor.unpack("I", "channel count")
        if count > 1024:
            raise FormatError(f"{cursor.path}: implausible channel count {count}")
        meta["channel_names"] = [
            _text(cursor.bytes(cursor.unpack("I", "channel name length"), "channel name"))
            for _ in range(count)
        ]
    if cursor.pos - start != size:
        raise FormatError(
            f"{cursor.path}: meta block says {size} bytes but its fields take "
            f"{cursor.pos - start} (meta version {version})"
        )
    return meta


def _read_sampling(cursor: _Cursor, meta: dict) -> tuple[DirectionSet, DirectionSet]:
    num_views = cursor.unpack("I", "view count")
    if num_views == 0 or num_views > 100_000:
        raise FormatError(f"{cursor.path}: implausible view count {num_views}")
    views, first_lights = [], None
    for v in range(num_views):
        views.append(cursor.unpack("2f", f"direction of view {v}"))
        num_lights = cursor.unpack("I", f"light count of view {v}")
        if num_lights == 0 or num_lights > 100_000:
            raise FormatError(f"{cursor.path}: implausible light count {num_lights} at view {v}")
        lights = cursor.array(np.dtype("<f4"), 2 * num_lights, f"lights of view {v}")
        lights = lights.reshape(-1, 2).astype(np.float64)
        if first_lights is None:
            first_lights = lights
        elif lights.shape != first_lights.shape or not np.allclose(lights, first_lights,
                                                                   atol=1e-4):
            raise FormatError(
                f"{cursor.path}: view {v} has a different light set from view 0; btfcl "
                "needs one light set shared by all views"
            )
    view_angles = np.degrees(np.array(views, dtype=np.float64))
    light_angles = np.degrees(first_lights)
    return identify(*view_angles.T), identify(*light_angles.T)


def _read_common_header(cursor: _Cursor, signature: str) -> dict:
    meta = _read_meta(cursor)
    meta["views"], meta["lights"] = _read_sampling(cursor, meta)
    meta["width"] = cursor.unpack("I", "width")
    meta["height"] = cursor.unpack("I", "height")
    if meta["width"] == 0 or meta["height"] == 0:
        raise FormatError(f"{cursor.path}: empty texture ({meta['width']} x {meta['height']})")
    meta["rotations"] = 0
    if signature.endswith("R"):
        count = cursor.unpack("I", "rotation count")
        cursor.bytes(count * 9 * 4, "rotation matrices")
        meta["rotations"] = count
    return meta


def _scalar_type(cursor: _Cursor, what: str) -> np.dtype:
    size = cursor.unpack("B", f"scalar size of {what}")
    if size not in SCALAR_TYPES:
        raise FormatError(f"{cursor.path}: {what} has scalar size {size}; expected 2, 4 or 8")
    return SCALAR_TYPES[size]


def _read_factor(cursor: _Cursor, what: str) -> tuple[np.ndarray, _Matrix]:
    """One factorisation block: S, U (rows x k), SxV (cols x k); returns U and SxV."""
    dtype = _scalar_type(cursor, what)
    k, rows, cols = cursor.unpack("3I", f"dimensions of {what}")
    cursor.bytes(k * dtype.itemsize, f"singular values of {what}")
    u = cursor.skip_matrix(dtype, rows, k, f"U of {what}")
    sxv = cursor.skip_matrix(dtype, cols, k, f"SxV of {what}")
    return u, sxv


def _undecorrelate(values: np.ndarray, model: int, mean: np.ndarray,
                   matrix: np.ndarray) -> np.ndarray:
    """Decorrelated channels (..., 3) back to RGB, following the Bonn colour models."""
    c = values
    if model == 0:
        return c
    if model == 1:
        return c @ YUV_TO_RGB.T
    if model == 3:
        return c @ matrix + mean
    if model == 4:
        return c @ YCOCG_TO_RGB.T
    y = np.exp(c[..., 0]) - DRR_EPS
    if model == 9:
        return np.stack([y, c[..., 1], c[..., 2]], axis=-1) @ YUV_TO_RGB.T
    if model == 10:
        uv = np.sign(c[..., 1:]) * np.exp(np.abs(c[..., 1:]) + np.log(DRR_EPS))
        return np.concatenate([y[..., None], uv], axis=-1) @ YUV_TO_RGB.T
    if model == 11:
        scale = (y + DRR_EPS)[..., None]
        return np.concatenate([y[..., None], c[..., 1:] * scale], axis=-1) @ YUV_TO_RGB.T
    if model == 12:
        return np.exp(c) - DRR_EPS
    raise AssertionError(model)  # rejected when the header is read


class UboBtfSource:
    """Texel source decoding a Bonn ``.btf`` file tile by tile."""

    def __init__(self, path: Path, meta: dict, kind: str, parts: dict):
        self.path = path
        self.meta = meta
        self.kind = kind
        self.parts = parts
        v, lcount = len(meta["views"]), len(meta["lights"])
        self._shape = (v, lcount, meta["height"], meta["width"], 3)
        self.chunks = None
        cosine = np.maximum(meta["lights"].vectors[:, 2], 0.0)
        self._cosine = None if meta["cosine_flag"] else cosine

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        return self._shape

    def _texels(self, rows: slice, cols: slice) -> np.ndarray:
        width = self.meta["width"]
        r = np.arange(*rows.indices(self.meta["height"]))
        c = np.arange(*cols.indices(width))
        return (r[:, None] * width + c[None, :]).ravel()

    def read(self, rows: slice, cols: slice) -> np.ndarray:
        texels = self._texels(rows, cols)
        nv, nl, _, _, _ = self._shape
        h = len(range(*rows.indices(self.meta["height"])))
        w = len(range(*cols.indices(self.meta["width"])))
        if self.kind == "DFMF":
            channels = []
            for u, sxv in self.parts["factors"]:
                channels.append(u @ np.asarray(sxv.mapped()[texels], dtype=np.float64).T)
            decorrelated = np.stack(channels, axis=-1)          # (V*L, texels, 3)
            rgb = _undecorrelate(decorrelated, self.parts["color_model"],
                                 self.parts["color_mean"], self.parts["color_matrix"])
        elif self.kind == "FMF":
            u, sxv = self.parts["factors"][0]
            values = u @ np.asarray(sxv.mapped()[texels], dtype=np.float64).T  # (V*L*3, n)
            if self.parts["drr_method"]:
                values = np.exp(values) - DRR_EPS
            rgb = values.reshape(nv * nl, 3, -1).transpose(0, 2, 1)
        else:
            rgb = self._read_pvf(texels)
        out = rgb.reshape(nv, nl, h, w, 3)
        if self._cosine is not None:
            out = out * self._cosine[None, :, None, None, None]
        return out.astype(np.float32)

    def _read_pvf(self, texels: np.ndarray) -> np.ndarray:
        nv, nl = self._shape[:2]
        out = np.empty((nv, nl, len(texels), 3))
        for v, (mean, components, weights, light_fields) in enumerate(self.parts["views"]):
            if light_fields:   # rows (channel + 3 light), columns texels
                block = weights.mapped()[texels].astype(np.float64) @ components.T
                block = block + mean[None, :]                    # (texels, L*3)
                out[v] = block.reshape(len(texels), nl, 3).transpose(1, 0, 2)
            else:              # rows (channel + 3 texel), columns lights
                rows = (texels[:, None] * 3 + np.arange(3)[None, :]).ravel()
                basis = components.mapped()[rows].astype(np.float64)
                block = basis @ weights.T + mean.mapped()[rows].astype(np.float64)  # (n*3, L)
                out[v] = block.reshape(len(texels), 3, nl).transpose(2, 0, 1)
        return out.reshape(nv * nl, len(texels), 3)


def _read_dfmf(cursor: _Cursor, meta: dict) -> dict:
    cursor.unpack("I", "component count")
    model = cursor.unpack("i", "colour model")
    if model not in COLOR_MODELS:
        raise FormatError(
            f"{cursor.path}: colour model {model} is not supported; supported: "
            + ", ".join(f"{k} ({v})" for k, v in COLOR_MODELS.items())
        )
    mean = np.array(cursor.unpack("3f", "colour mean"))
    matrix = cursor.array(np.dtype("<f4"), 9, "colour transformation").reshape(3, 3)
    factors = []
    texels = meta["width"] * meta["height"]
    directions = len(meta["views"]) * len(meta["lights"])
    for c in range(len(meta["channel_names"])):
        u, sxv = _read_factor(cursor, f"channel {c}")
        if (u.rows, sxv.rows) == (texels, directions):
            u, sxv = sxv, u
        if (u.rows, sxv.rows) != (directions, texels):
            raise FormatError(
                f"{cursor.path}: channel {c} factors have {u.rows} and {sxv.rows} rows; "
                f"expected {directions} (views x lights) and {texels} (texels)"
            )
        factors.append((u.load(), sxv))
    return {"factors": factors, "color_model": model, "color_mean": mean,
            "color_matrix": matrix.astype(np.float64)}


def _read_fmf(cursor: _Cursor, meta: dict, extended: bool) -> dict:
    header_version = cursor.unpack("B", "FMF header version") if extended else 0
    drr_method = cursor.unpack("I", "dynamic range method") if header_version >= 1 else 0
    if header_version >= 2:
        hw = cursor.unpack("2I", "height map size")
        cursor.bytes(hw[0] * hw[1] * 2, "height map")
    if header_version >= 3:
        raise FormatError(f"{cursor.path}: FMF header version {header_version} is not supported")
    cursor.unpack("I", "component count")
    u, sxv = _read_factor(cursor, "FMF factors")
    directions = len(meta["views"]) * len(meta["lights"]) * 3
    texels = meta["width"] * meta["height"]
    if (u.rows, sxv.rows) != (directions, texels):
        raise FormatError(
            f"{cursor.path}: FMF factors have {u.rows} and {sxv.rows} rows; expected "
            f"{directions} (views x lights x 3) and {texels} (texels)"
        )
    return {"factors": [(u.load(), sxv)], "drr_method": drr_method}


def _read_pvf(cursor: _Cursor, meta: dict) -> dict:
    cursor.unpack("I", "component count")
    slots = cursor.unpack("I", "view slot count")
    nl, texels = len(meta["lights"]), meta["width"] * meta["height"]
    if slots != len(meta["views"]):
        raise FormatError(f"{cursor.path}: {slots} PCA blocks for {len(meta['views'])} views")
    views = []
    for v in range(slots):
        dtype = _scalar_type(cursor, f"view {v}")
        k, num_weights, dimension = cursor.unpack("3I", f"dimensions of view {v}")
        cursor.bytes(k * dtype.itemsize, f"eigenvalues of view {v}")
        mean = cursor.skip_matrix(dtype, dimension, 1, f"mean of view {v}")
        components = cursor.skip_matrix(dtype, dimension, k, f"components of view {v}")
        weights = cursor.skip_matrix(dtype, num_weights, k, f"weights of view {v}")
        if (dimension, num_weights) == (3 * nl, texels):
            views.append((mean.load()[:, 0], components.load(), weights, True))
        elif (dimension, num_weights) == (3 * texels, nl):
            views.append((mean, components, weights.load(), False))
        else:
            raise FormatError(
                f"{cursor.path}: view {v} PCA is {dimension} x {num_weights}; expected "
                f"{3 * nl} x {texels} (light fields) or {3 * texels} x {nl} (images)"
            )
    return {"views": views}


def read_ubo_btf(path: str | Path) -> Btf:
    """Open a Bonn ``.btf`` file; values are decoded lazily, tile by tile.

    Raises
    ------
    FormatError
        Unknown signature or version, truncated file, or inconsistent sizes; the message
        names the file and the field.
    """
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    cursor = _Cursor(path)
    try:
        head = cursor.bytes(min(10, cursor.size), "signature")
        signature = next((s for s in SIGNATURES if head.startswith(s.encode())), None)
        if signature is None:
            raise FormatError(
                f"{path}: unknown signature {head!r}; expected one of {', '.join(SIGNATURES)}"
            )
        cursor.pos = len(signature)
        if signature.startswith("!PVF"):
            magic = cursor.unpack("i", "PVF format marker")
            if magic == _LEGACY_PVF_MAGIC:
                raise FormatError(f"{path}: legacy PVF files (marker 301074) are not supported")
            cursor.pos = len(signature)
        meta = _read_common_header(cursor, signature)
        if len(meta["channel_names"]) != 3:
            raise FormatError(
                f"{path}: {len(meta['channel_names'])} channels "
                f"({', '.join(meta['channel_names'])}); btfcl reads RGB (3 channels) only"
            )
        if signature.startswith("!DFMF"):
            kind, parts = "DFMF", _read_dfmf(cursor, meta)
        elif signature.startswith("!FMF"):
            kind, parts = "FMF", _read_fmf(cursor, meta, extended=signature == "!FMF12FCER")
        else:
            kind, parts = "PVF", _read_pvf(cursor, meta)
    finally:
        cursor.close()
    provenance = {
        "format": "ubo-btf", "path": str(path), "signature": signature,
        "measurement_setup": meta["measurement_setup"], "image_sensor": meta["image_sensor"],
        "light_source": meta["light_source"], "rgb_scale_factor": meta["rgb_scale_factor"],
        "cosine_flag": meta["cosine_flag"], "rotations": meta["rotations"],
    }
    if kind == "DFMF":
        provenance["color_model"] = COLOR_MODELS[parts["color_model"]]
    source = UboBtfSource(path, meta, kind, parts)
    return Btf(source, meta["views"], meta["lights"], provenance=provenance)
