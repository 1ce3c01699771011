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
from btfcl.output.model import read_manifest, read_textures

__all__ = ["fit_model", "get_spec", "load_model", "open_btf_or_model", "specs"]


def load_model(path: str | Path) -> FittedModel:
    """Read a fitted model's output folder into its reference decoder."""
    path = Path(path)
    manifest = read_manifest(path)
    try:
        spec = get_spec(manifest["model"])
    except BtfclError as error:
        raise FormatError(f"{path}: {error}") from None
    return spec.decoder(path, manifest, read_textures(path, manifest))


def open_btf_or_model(path: str | Path, progress: bool = False) -> Btf:
    """The BTF at ``path``: data in any format :func:`btfcl.io.open_btf` reads, or a fitted
    model's output folder decoded at its measured directions."""
    if describe_format(path) == "model":
        return load_model(path).btf()
    return open_btf(path, progress=progress)
