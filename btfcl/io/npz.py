"""The plain ``.npz`` container: ``data[V, L, H, W, 3]``, ``views[V, 2]``, ``lights[L, 2]``.

Directions are (theta, phi) in degrees. Optional entries: ``value_scale`` (scalar) and
``provenance`` (a JSON string). An npz member cannot be memory-mapped, so the whole array is
read into memory; use the chunked store for materials larger than memory.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from btfcl.core.atomic import atomic_output
from btfcl.core.btf import Btf
from btfcl.core.directions import DirectionSet, identify
from btfcl.core.errors import DAMAGED_FILE_ERRORS, DirectionError, FormatError
from btfcl.core.precision import data_values


def _directions(archive, key: str, path: Path) -> DirectionSet:
    angles = np.asarray(archive[key], dtype=np.float64)
    if angles.ndim != 2 or angles.shape[1] != 2:
        raise FormatError(f"{path}: '{key}' must have shape (N, 2) of (theta, phi) degrees, "
                          f"got {angles.shape}")
    try:
        return identify(angles[:, 0], angles[:, 1])
    except DirectionError as error:
        raise FormatError(f"{path}: '{key}': {error}") from None


def _provenance(archive, path: Path) -> dict:
    if "provenance" not in archive.files:
        return {}
    try:
        provenance = json.loads(str(archive["provenance"]))
    except json.JSONDecodeError as error:
        raise FormatError(f"{path}: 'provenance' is not valid JSON ({error})") from None
    if not isinstance(provenance, dict):
        raise FormatError(f"{path}: 'provenance' must be a JSON object")
    return provenance


def read_npz(path: str | Path) -> Btf:
    """Read an npz BTF into memory, checking every field."""
    path = Path(path)
    if path.is_file() and not zipfile.is_zipfile(path):      # np.load would try a pickle
        raise FormatError(f"{path}: not a readable npz file (no zip directory: "
                          "truncated, or not an npz)")
    try:
        with np.load(path, allow_pickle=False) as archive:
            missing = [k for k in ("data", "views", "lights") if k not in archive.files]
            if missing:
                raise FormatError(f"{path}: missing field(s) {', '.join(missing)}; an npz BTF "
                                  "needs data[V, L, H, W, 3], views[V, 2] and lights[L, 2]")
            data = archive["data"]
            views = _directions(archive, "views", path)
            lights = _directions(archive, "lights", path)
            scale = float(archive["value_scale"]) if "value_scale" in archive.files else 1.0
            provenance = _provenance(archive, path)
    except FormatError:
        raise
    except DAMAGED_FILE_ERRORS as error:
        raise FormatError(f"{path}: not a readable npz file ({error})") from None
    if not np.issubdtype(data.dtype, np.floating):
        raise FormatError(f"{path}: 'data' must be floating point, got {data.dtype}")
    expected = (len(views), len(lights))
    if data.ndim != 5 or data.shape[:2] != expected or data.shape[4] != 3:
        raise FormatError(f"{path}: 'data' has shape {data.shape}, expected "
                          f"({expected[0]}, {expected[1]}, H, W, 3) for {expected[0]} views and "
                          f"{expected[1]} lights")
    return Btf.from_array(data, views, lights, value_scale=scale,
                          provenance={**provenance, "format": "npz", "path": str(path)})


def write_npz(btf: Btf, path: str | Path, half: bool = False) -> None:
    """Write a BTF as an uncompressed npz, float32 or (``half``) float16; the whole BTF
    passes through memory."""
    provenance = btf.provenance
    with atomic_output(path) as temporary, open(temporary, "wb") as handle:
        np.savez(
            handle,
            data=data_values(btf.to_array(), half, str(path)),
            views=np.stack([btf.views.theta_deg, btf.views.phi_deg], axis=1),
            lights=np.stack([btf.lights.theta_deg, btf.lights.phi_deg], axis=1),
            value_scale=np.float64(btf.value_scale),
            provenance=np.str_(json.dumps(provenance)),
        )
