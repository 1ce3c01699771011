"""Write-then-rename, so that a failed or interrupted write never leaves partial output."""

from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        path.unlink(missing_ok=True)


@contextmanager
def atomic_output(target: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary sibling of ``target`` to write a file or folder into.

    On normal exit the temporary path replaces ``target`` (an existing file or folder of that
    name is removed only then); on an exception it is deleted and ``target`` is untouched.
    The temporary name keeps ``target``'s suffix, so writers that dispatch on it still work.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = target.with_name(f".{target.stem}.partial-{uuid.uuid4().hex[:8]}{target.suffix}")
    try:
        yield temporary
    except BaseException:
        _remove(temporary)
        raise
    if not temporary.exists():
        raise FileNotFoundError(f"nothing was written to {temporary} for {target}")
    if target.is_dir() and not target.is_symlink():
        backup = target.with_name(f".{target.name}.old-{uuid.uuid4().hex[:8]}")
        target.rename(backup)
        temporary.rename(target)
        _remove(backup)
    else:
        os.replace(temporary, target)
