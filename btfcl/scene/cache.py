"""Content-addressed cache of scene-build results.

An entry's key is a hash of everything its result depends on: the input data's bytes, the
model and its options, the software (btfcl's version and the digest of its own sources,
kernels and shaders) and the part of the scene that shapes the data (resolution, the
directions kept, colour). Equal keys mean equal results, so a hit is reused as it is.
File digests are remembered per (path, size, modification time), so an unchanged rebuild
does not read its inputs again.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

from btfcl.core.atomic import atomic_output
from btfcl.core.digest import digest_of

_CHUNK = 8 * 2**20


def _stat_key(path: Path) -> list:
    status = path.stat()
    return [str(path), status.st_size, status.st_mtime_ns, status.st_ino]


class Cache:
    """Results under ``root``: model folders ``fits/KEY`` and trial tables
    ``trials/KEY.json``."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self._digests_path = self.root / "file-digests.json"
        try:
            self._digests = json.loads(self._digests_path.read_text())
        except (OSError, ValueError):
            self._digests = {}

    def file_digest(self, path: Path) -> str:
        """Digest of a file's bytes, or of a folder's files (names and bytes), remembered by
        their sizes and modification times."""
        path = Path(path).resolve()
        files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
        stamp = digest_of([_stat_key(p) for p in files])
        known = self._digests.get(str(path))
        if known is not None and known[0] == stamp:
            return known[1]
        h = hashlib.blake2b(digest_size=16)
        for file in files:
            h.update(str(file.relative_to(path) if path.is_dir() else file.name).encode())
            with open(file, "rb") as stream:
                while chunk := stream.read(_CHUNK):
                    h.update(chunk)
        self._digests[str(path)] = [stamp, h.hexdigest()]
        self._save_digests()
        return h.hexdigest()

    def _save_digests(self) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        with atomic_output(self._digests_path) as temporary:
            temporary.write_text(json.dumps(self._digests, indent=1))

    def path(self, kind: str, key: str, suffix: str = "") -> Path:
        """Where the entry ``key`` of ``kind`` (fits, sources, trials) lives."""
        return self.root / kind / f"{key}{suffix}"

    def has(self, kind: str, key: str, suffix: str = "") -> bool:
        return self.path(kind, key, suffix).exists()


def copy_tree(source: Path, target: Path) -> None:
    """Copy the files of the folder ``source`` to ``target`` (replacing it). Outputs are
    independent copies, not links: editing an output file never changes the cache entry."""
    with atomic_output(target, directory=True) as temporary:
        temporary.mkdir()
        for file in source.iterdir():
            shutil.copy2(file, temporary / file.name)
