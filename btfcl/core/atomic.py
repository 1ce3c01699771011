"""Write-then-rename, so that a failed or interrupted write never leaves partial output,
and an existing file or folder is replaced only when it is btfcl's own output."""

from __future__ import annotations

import json
import os
import shutil
import uuid
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from btfcl.core.errors import BtfclError

# A test of one entry of a folder: its path parts relative to the folder, and whether it is
# a folder; True when btfcl writes such an entry there.
Accepts = Callable[[tuple[str, ...], bool], bool]
# Recognises a folder of one kind btfcl writes by its marker file: the test of the entries
# that kind holds, or None for a folder of another kind.
FolderKind = Callable[[Path], Accepts | None]
_FOLDER_KINDS: list[FolderKind] = []


class OutputError(BtfclError):
    """An output path that cannot or must not be written."""


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        path.unlink(missing_ok=True)


def read_json_object(file: Path) -> dict | None:
    """The JSON object in ``file``; None when it is missing, unreadable or not an object."""
    try:
        value = json.loads(file.read_text())
    except (OSError, ValueError):
        return None
    return value if isinstance(value, dict) else None


def register_folder_kind(recognise: FolderKind) -> FolderKind:
    """Declare a kind of folder btfcl writes (a model output, a store, an EXR folder), so that
    :func:`atomic_output` may replace such a folder when it holds nothing else; its writer's
    module registers it (usable as a decorator)."""
    _FOLDER_KINDS.append(recognise)
    return recognise


def _own_entries(path: Path) -> Accepts | None:
    """The test of what btfcl writes into ``path``, from the first registered kind that
    recognises it; None when none does."""
    return next((accepts for recognise in _FOLDER_KINDS
                 if (accepts := recognise(path)) is not None), None)


def _raise(error: OSError) -> None:
    raise error


def _foreign_entry(path: Path, accepts: Accepts) -> str | None:
    """The first entry under ``path`` (relative, '/'-separated) that btfcl does not write
    there: refused by ``accepts``, a link, not a plain file or folder, or unreadable."""
    try:
        for folder, dirs, files in os.walk(path, onerror=_raise):
            for name in sorted(dirs) + sorted(files):
                entry = Path(folder, name)
                parts = entry.relative_to(path).parts
                is_dir = name in dirs
                if entry.is_symlink() or not (is_dir or entry.is_file()) \
                        or not accepts(parts, is_dir):
                    return "/".join(parts)
    except OSError as error:
        return os.path.relpath(error.filename or path, path)
    return None


def is_own_folder(path: Path) -> bool:
    """True for a folder btfcl wrote (a store, a model output, or an EXR folder) that holds
    nothing but the files btfcl writes there."""
    accepts = _own_entries(path)
    return accepts is not None and _foreign_entry(path, accepts) is None


def _check_folder(target: Path) -> None:
    """Refuse to replace a folder that is not btfcl's output, or not only btfcl's output."""
    accepts = _own_entries(target)
    if accepts is None:
        raise OutputError(
            f"{target} exists and is not a btfcl output; remove it or choose another name"
        )
    foreign = _foreign_entry(target, accepts)
    if foreign is not None:
        raise OutputError(
            f"{target} holds {foreign!r}, which btfcl did not write: the folder is not only "
            "btfcl's output, and replacing it would delete that; move it out or choose "
            "another name"
        )


def _check_target(target: Path, directory: bool) -> None:
    if target.name in ("", ".", ".."):
        raise OutputError(f"{str(target)!r} is not a file or folder name to write")
    if target.is_dir() and not target.is_symlink():
        if not directory:
            raise OutputError(f"{target} is an existing folder; choose a file name")
        _check_folder(target)
    elif target.exists() and directory:
        raise OutputError(f"{target} is an existing file; a folder is written there")
    existing = next((p for p in (target.parent, *target.parent.parents) if p.exists()),
                    Path("/"))
    if not existing.is_dir():
        raise OutputError(f"cannot write {target}: {existing} is not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write {target}: {existing} is not writable")


def check_output(target: str | os.PathLike, directory: bool,
                 reads: Iterable[str | os.PathLike] = ()) -> None:
    """OutputError now, before any work, where :func:`atomic_output` would refuse ``target``
    (a file, or with ``directory`` a folder), or where ``target`` is, holds or lies inside
    one of the local paths the command ``reads``."""
    target = Path(target)
    _check_target(target, directory)
    written = target.parent.resolve() / target.name     # a link there is replaced, not followed
    for source in reads:
        read = Path(source).resolve()
        if written == read or read.is_relative_to(written) or written.is_relative_to(read):
            relation = ("is" if written == read else
                        "holds" if read.is_relative_to(written) else "lies inside")
            raise OutputError(f"the output {target} {relation} the input {source}, which "
                              "writing it would destroy; choose another output")


def _write_error(target: Path, error: OSError) -> OutputError:
    return OutputError(f"cannot write {target} ({error.strerror or error})")


def _make_parent(target: Path) -> None:
    """Create the folders above ``target``; OutputError naming the one that cannot be made
    (root passes the access check, so this is where e.g. /proc refuses it)."""
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise OutputError(f"cannot write {target}: cannot create the folder "
                          f"{error.filename or target.parent} ({error.strerror or error})"
                          ) from None


def _replace(temporary: Path, target: Path) -> None:
    """Move ``temporary`` to ``target``; a folder there is kept until the move succeeded."""
    if target.is_dir() and not target.is_symlink():
        backup = target.with_name(f".{target.name}.old-{uuid.uuid4().hex[:8]}")
        target.rename(backup)
        try:
            temporary.rename(target)
        except OSError:
            backup.rename(target)
            raise
        _remove(backup)
    else:
        os.replace(temporary, target)


@contextmanager
def atomic_output(target: str | os.PathLike, directory: bool = False) -> Iterator[Path]:
    """Yield a temporary sibling of ``target`` to write a file (or, with ``directory``, a
    folder) into.

    On normal exit the temporary replaces ``target``; on an exception (or an interrupt) it
    is deleted and ``target`` is untouched. An existing ``target`` is replaced only by the same
    kind of thing, and a folder only when btfcl wrote it and it holds nothing else
    (:func:`is_own_folder`). The temporary name keeps ``target``'s suffix, so writers that
    dispatch on it still work. Operating-system errors become OutputError naming ``target``.
    """
    target = Path(target)
    _check_target(target, directory)
    _make_parent(target)
    temporary = target.with_name(f".{target.stem}.partial-{uuid.uuid4().hex[:8]}{target.suffix}")
    try:
        try:
            yield temporary
        except OSError as error:
            raise _write_error(target, error) from None
        if not temporary.exists():
            raise OutputError(f"nothing was written for {target}")
        try:
            _replace(temporary, target)
        except OSError as error:
            raise _write_error(target, error) from None
    except BaseException:
        _remove(temporary)
        raise
