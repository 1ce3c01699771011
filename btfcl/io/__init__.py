"""Readers and writers for every BTF format btfcl knows (docs/formats.md).

``open_btf`` recognises a path by its form: ``*.npz``, ``*.btf`` (Bonn binary), a zarr store
folder, or a folder / ``*.zip`` of (view, light) images. A fitted model's output folder is
recognised (``describe_format`` says ``model``) but decoded by the models layer:
:func:`btfcl.models.open_btf_or_model`. ``save_btf`` writes ``*.npz``,
``*.zarr`` (chunked store) or a folder of EXR images (a name without suffix or ending in
``.exr``).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from btfcl.core.atomic import check_output
from btfcl.core.btf import Btf
from btfcl.core.errors import FormatError
from btfcl.io.imageset import ImageSet, read_image_set, write_exr_folder
from btfcl.io.npz import read_npz, write_npz
from btfcl.io.store import StoreWriter, is_store, is_url, local_paths, read_store, write_store
from btfcl.io.ubo_btf import read_ubo_btf

__all__ = ["check_btf_output", "convert", "describe_format", "open_btf", "output_format",
           "save_btf"]
# the suffixes save_btf writes, and the formats they name
WRITTEN_FORMATS = {".npz": "npz", ".zarr": "store", "": "exr-folder", ".exr": "exr-folder"}


def describe_format(path: str | Path) -> str:
    """The format name :func:`open_btf` would use for ``path`` (a URL is a chunked store)."""
    if is_url(path):
        return "store"
    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: no such file or folder")
    suffix = path.suffix.lower()
    if path.is_dir():
        if is_store(path):
            return "store"
        if (path / "manifest.json").is_file():
            return "model"
        if (path / "eps.npy").is_file():        # the eps map every fitted model's output has
            raise FormatError(f"{path}: a fitted model's output folder without its "
                              "manifest.json (an interrupted copy?)")
        if suffix == ".zarr":
            raise FormatError(f"{path}: a .zarr folder without zarr.json is not a readable "
                              "store (interrupted copy?)")
        return "exr-folder" if (path / "directions.json").is_file() else "image-set"
    if suffix == ".npz":
        return "npz"
    if suffix == ".btf":
        return "ubo-btf"
    if suffix == ".zip":
        return "image-set"
    raise FormatError(
        f"{path}: unknown BTF format {suffix!r}; btfcl reads .npz, .btf, .zip, zarr store "
        "folders and folders of images"
    )


def open_btf(path: str | Path, progress: bool = False) -> Btf:
    """Open a BTF of any data format (image sets are decoded into memory); FormatError for a
    fitted model's output folder."""
    kind = describe_format(path)
    if kind == "npz":
        return read_npz(path)
    if kind == "ubo-btf":
        return read_ubo_btf(path)
    if kind == "store":
        return read_store(path)
    if kind == "model":
        raise FormatError(f"{path}: a fitted model's output folder, not BTF data; decode it "
                          "with btfcl.models.open_btf_or_model or load_model")
    return read_image_set(path, progress=progress)  # image-set and exr-folder


def output_format(path: str | Path) -> str:
    """The format :func:`save_btf` writes at ``path`` ("npz", "store" or "exr-folder"), from
    its suffix; FormatError for a suffix it does not write."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in WRITTEN_FORMATS:
        raise FormatError(
            f"{path}: cannot write {suffix!r}; use .npz, .zarr (chunked store) or a folder "
            "name without suffix or ending in .exr (EXR images)"
        )
    return WRITTEN_FORMATS[suffix]


def check_btf_output(path: str | Path, reads: Iterable[str | Path] = ()) -> None:
    """Before any work: BtfclError where :func:`save_btf` would refuse ``path`` (its suffix,
    an existing target it must not replace), or where ``path`` is, holds or lies inside one
    of the local paths ``reads`` (a ``file://`` URL's path among them; other URLs are
    never one)."""
    check_output(path, output_format(path) != "npz", local_paths(reads))


def save_btf(btf: Btf, path: str | Path, half: bool = False, progress: bool = False) -> None:
    """Write ``btf`` in the format its name implies: .npz, .zarr, or else an EXR folder."""
    kind = output_format(path)
    if kind == "npz":
        write_npz(btf, path, half=half)
    elif kind == "store":
        write_store(btf, path, dtype="float16" if half else "float32")
    else:
        write_exr_folder(btf, path, half=half, progress=progress)


def convert(source: str | Path | Btf, target: str | Path, half: bool = False,
            progress: bool = False) -> Btf:
    """Write ``source`` (a path or an opened BTF) in ``target``'s format; image sets stream
    into a store view by view."""
    if isinstance(source, Btf):
        save_btf(source, target, half=half, progress=progress)
        return open_btf(target)
    if describe_format(source) == "image-set" and Path(target).suffix.lower() == ".zarr":
        with ImageSet(source) as images, StoreWriter(
            target, images.shape, images.views, images.lights, images.value_scale,
            images.provenance, dtype="float16" if half else "float32",
        ) as writer:
            for v, slab in images.view_slabs(progress):
                writer.write_view(v, slab)
        return writer.btf()
    btf = open_btf(source, progress=progress)
    save_btf(btf, target, half=half, progress=progress)
    return open_btf(target)
