"""Write-then-rename, so that a failed or interrupted write never leaves partial output,
and an existing file or folder is replaced only when it is btfcl's own output."""

from __future__ import annotations

import json
import os
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from btfcl.core.errors import BtfclError

# Files btfcl writes into the folders it creates (EXR folders and zarr stores).
_OWN_FOLDER_FILES = ("directions.json", "zarr.json")


class OutputError(BtfclError):
    """An output path that cannot or must not be written."""


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        path.unlink(missing_ok=True)


def is_own_folder(path: Path) -> bool:
    """True for a folder btfcl wrote: a store, a model output, or an EXR folder."""
    manifest = path / "manifest.json"
    if manifest.is_file():
        try:
            return json.loads(manifest.read_text()).get("format") == "btfcl-model"
        except (OSError, ValueError, AttributeError):
            return False
    zarr_json = path / "zarr.json"
    if zarr_json.is_file():
        try:
            attributes = json.loads(zarr_json.read_text()).get("attributes", {})
        except (OSError, ValueError, AttributeError):
            return False
        return attributes.get("format") == "btfcl-store"
    index = path / "directions.json"
    if not index.is_file():
        return False
    try:
        written_by = json.loads(index.read_text()).get("written_by")
    except (OSError, ValueError, AttributeError):
        return False
    others = [p for p in path.iterdir() if p.name != "directions.json"]
    return written_by == "btfcl" and all(p.suffix == ".exr" and p.is_file() for p in others)


def _check_target(target: Path, directory: bool) -> None:
    if target.name in ("", ".", ".."):
        raise OutputError(f"{str(target)!r} is not a file or folder name to write")
    if target.is_dir() and not target.is_symlink():
        if not directory:
            raise OutputError(f"{target} is an existing folder; choose a file name")
        if not is_own_folder(target):
            raise OutputError(
                f"{target} exists and is not a btfcl output; remove it or choose another name"
            )
    elif target.exists() and directory:
        raise OutputError(f"{target} is an existing file; a folder is written there")
    parent = target.parent
    if parent.exists() and not parent.is_dir():
        raise OutputError(f"cannot write {target}: {parent} is not a folder")
    existing = next((p for p in (parent, *parent.parents) if p.exists()), Path("/"))
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write {target}: {existing} is not writable")


@contextmanager
def atomic_output(target: str | os.PathLike, directory: bool = False) -> Iterator[Path]:
    """Yield a temporary sibling of ``target`` to write a file (or, with ``directory``, a
    folder) into.

    On normal exit the temporary replaces ``target``; on an exception (or an interrupt) it
    is deleted and ``target`` is untouched. An existing ``target`` is replaced only by the same
    kind of thing, and a folder only when btfcl wrote it (:func:`is_own_folder`). The temporary
    name keeps ``target``'s suffix, so writers that dispatch on it still work.
    """
    target = Path(target)
    _check_target(target, directory)
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = target.with_name(f".{target.stem}.partial-{uuid.uuid4().hex[:8]}{target.suffix}")
    try:
        try:
            yield temporary
        except OSError as error:
            raise OutputError(f"cannot write {target} ({error.strerror or error})") from None
        if not temporary.exists():
            raise OutputError(f"nothing was written for {target}")
        if target.is_dir() and not target.is_symlink():
            backup = target.with_name(f".{target.name}.old-{uuid.uuid4().hex[:8]}")
            target.rename(backup)
            temporary.rename(target)
            _remove(backup)
        else:
            os.replace(temporary, target)
    except BaseException:
        _remove(temporary)
        raise
