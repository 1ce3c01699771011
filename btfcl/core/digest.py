"""Digests for content-addressed results (the scene cache, fit checkpoints): of JSON-ready
values, and of the software itself."""

from __future__ import annotations

import hashlib
import json
from functools import cache
from pathlib import Path

from btfcl import __version__
from btfcl.core.resources import glsl_dir, kernel_dir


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


