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
import inspect
import json
import shutil
from functools import cache
from pathlib import Path

from btfcl import __version__
from btfcl.core.atomic import atomic_output
from btfcl.core.resources import glsl_dir, kernel_dir
from btfcl.models import get_spec

_CHUNK = 8 * 2**20


def digest_of(value) -> str:
    """Hex digest of a JSON-ready value (keys sorted)."""
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.blake2b(text.encode(), digest_size=16).hexdigest()


@cache
def software_digest() -> str:
    """btfcl's version and the digest of every source file, kernel and shader it runs."""
    package = Path(__file__).resolve().parents[1]
    files = sorted(package.rglob("*.py")) + sorted(kernel_dir().glob("*")) \
        + sorted(glsl_dir().glob("*.glsl"))
    h = hashlib.blake2b(__version__.encode(), digest_size=16)
    for path in files:
        if path.is_file():
            h.update(path.name.encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def model_digest(name: str) -> str:
    """Digest of the files that define model ``name`` outside btfcl's own sources (those
    :func:`software_digest` covers): a registered model's modules and GLSL snippets."""
    spec = get_spec(name)
    own = (Path(__file__).resolve().parents[1], kernel_dir().resolve(), glsl_dir().resolve())
    files = {Path(inspect.getsourcefile(kind)).resolve() for kind in (spec.fitter, spec.decoder)}
    files |= {path.resolve() for path in spec.glsl.snippet_paths()}
    h = hashlib.blake2b(digest_size=16)
    for path in sorted(f for f in files if not any(f.is_relative_to(d) for d in own)):
        h.update(str(path).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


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
