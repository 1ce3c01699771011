"""The BTF models btfcl fits: fitting one (:func:`fit_model`), reading a fitted model back
for decoding (:func:`load_model`), and each model's spec (:func:`get_spec`, :func:`specs`)."""

from __future__ import annotations

from pathlib import Path

from btfcl.core.btf import Btf
from btfcl.core.errors import BtfclError, FormatError
from btfcl.io import describe_format, open_btf
from btfcl.models.decoder import FittedModel
from btfcl.models.driver import fit_model
from btfcl.models.registry import get_spec, specs
from btfcl.output.model import at_level, read_manifest, read_textures

__all__ = ["fit_model", "get_spec", "load_model", "open_btf_or_model", "specs"]


def load_model(path: str | Path, level: int = 0) -> FittedModel:
    """Read a fitted model's output folder into its reference decoder; with ``level`` that
    of its mip level ``level`` (a material of H / 2^level x W / 2^level texels)."""
    path = Path(path)
    manifest = read_manifest(path)
    try:
        spec = get_spec(manifest["model"])
    except BtfclError as error:
        raise FormatError(f"{path}: {error}") from None
    textures = read_textures(path, manifest)
    try:
        return spec.decoder(path, *at_level(manifest, textures, level))
    except FormatError as error:
        raise FormatError(f"{path}: {error}") from None


def open_btf_or_model(path: str | Path, progress: bool = False) -> Btf:
    """The BTF at ``path``: data in any format :func:`btfcl.io.open_btf` reads, or a fitted
    model's output folder decoded at its measured directions."""
    if describe_format(path) == "model":
        return load_model(path).btf()
    return open_btf(path, progress=progress)
