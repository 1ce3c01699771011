"""The BTF models btfcl fits, by name, and loading a fitted model back for decoding."""

from __future__ import annotations

from pathlib import Path

from btfcl.core.errors import BtfclError
from btfcl.models import laf, lpca, pca, rf
from btfcl.models.base import FittedModel
from btfcl.output.model import read_manifest, read_textures

DECODERS: dict[str, type[FittedModel]] = {
    "laf": laf.LafModel, "slaf": laf.SlafModel, "rf": rf.RfModel,
    "pca": pca.PcaModel, "lpca": lpca.LpcaModel}
FITTERS = {"laf": laf.fit, "slaf": laf.fit_slaf, "rf": rf.fit, "pca": pca.fit, "lpca": lpca.fit}


def load_model(path: str | Path) -> FittedModel:
    """Read a fitted model's output folder into its reference decoder."""
    path = Path(path)
    manifest = read_manifest(path)
    decoder = DECODERS.get(manifest["model"])
    if decoder is None:
        raise BtfclError(f"{path}: model {manifest['model']!r} is not one btfcl decodes "
                         f"({', '.join(DECODERS)})")
    return decoder(path, manifest, read_textures(path, manifest))


def open_btf_or_model(path: str | Path, progress: bool = False):
    """The BTF at ``path``: data in any format :func:`btfcl.io.open_btf` reads, or a fitted
    model's output folder decoded at its measured directions."""
    from btfcl.io import describe_format, open_btf

    if describe_format(path) == "model":
        return load_model(path).btf()
    return open_btf(path, progress=progress)
