"""Finished tiles kept beside the output, so that a fit that was stopped (Ctrl-C, SIGTERM, a
crashed client) and is started again with the same command fits only the tiles it had not
finished. Content-addressed like the scene cache: a pass's tiles live under a key of
everything they depend on (the source, the model and its options, the tile shape, the
software, and the pass's work itself, e.g. PCA's basis), so a changed input never reuses a
stale tile. The folder ``.OUTPUT.checkpoint`` is removed once the output is written."""

from __future__ import annotations

import hashlib
import os
import shutil
import uuid
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future
from pathlib import Path

import numpy as np
import zarr

from btfcl.core import direct_file
from btfcl.core.digest import digest_of
from btfcl.core.directions import DirectionSet
from btfcl.core.errors import FormatError
from btfcl.core.threads import BackgroundThread
from btfcl.io.store import is_url, read_store
from btfcl.models.fitter import FitRun, TileExecutor, TileWork

PENDING_WRITES = 4      # finished tiles that may wait for their checkpoint file at once
SUFFIX = ".tile"        # a kept tile's file (btfcl.core.direct_file)
WRITER = "btfcl checkpoint writer"      # the name of the thread that writes them


def fingerprint(value, digest=None) -> str:
    """A stable digest of a pass's work and what it holds (arrays by their bytes, direction
    sets by their angles, whatever the objects have cached)."""
    h = digest or hashlib.blake2b(digest_size=16)
    if isinstance(value, TileWork):
        h.update(f"{type(value).__module__}.{type(value).__qualname__}".encode())
        fingerprint(value.__getstate__(), h)
    elif isinstance(value, DirectionSet):
        fingerprint((value.theta_deg, value.phi_deg), h)
    elif isinstance(value, np.ndarray):
        h.update(f"{value.dtype}{value.shape}".encode())
        h.update(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, dict):
        for key in sorted(value, key=repr):
            h.update(repr(key).encode())
            fingerprint(value[key], h)
    elif isinstance(value, (list, tuple)):
        h.update(f"{type(value).__name__}{len(value)}".encode())
        for item in value:
            fingerprint(item, h)
    else:
        h.update(repr(value).encode())
    return h.hexdigest()


def store_identity(path: Path | str) -> str:
    """A digest of a store folder's files by name, size and modification time (a changed
    store gives another; reading its gigabytes is not needed); of a store at a URL, its URL
    and metadata (shape, chunks, attributes)."""
    if is_url(path):
        data = read_store(path).source.array
        return digest_of({"store": str(path), "shape": data.shape, "chunks": data.chunks,
                          "attributes": dict(zarr.open_group(str(path), mode="r").attrs)})
    path = Path(path).resolve()
    entries = sorted((str(p.relative_to(path)), p.stat().st_size, p.stat().st_mtime_ns)
                     for p in path.rglob("*") if p.is_file())
    return digest_of({"store": str(path), "files": entries})


def _keep(kept: Path, result: object) -> None:
    """Write ``result`` to ``kept`` through a partial file, renamed when complete; past the
    page cache (a kept tile is read again only by a resumed run)."""
    partial = kept.with_name(f".{kept.name}.{uuid.uuid4().hex[:8]}")
    try:
        direct_file.dump(result, partial)
        os.replace(partial, kept)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise


def checkpoint_folder(output: Path) -> Path:
    """Where the finished tiles of a fit of ``output`` are kept."""
    return output.with_name(f".{output.name}.checkpoint")


class Checkpoint(TileExecutor):
    """Runs tiles on ``inner`` and keeps each finished one in ``folder`` under the key of
    ``identity`` (a JSON-ready description of everything but the pass) and the pass; a tile
    found there is not run again. ``restored`` and ``computed`` count the tiles of this run."""

    def __init__(self, inner: TileExecutor, folder: Path, identity: dict):
        self.inner, self.folder, self.identity = inner, Path(folder), identity
        self.restored = self.computed = 0

    def map(self, run: FitRun, work: TileWork, description: str,
            grid: list[tuple[slice, slice]]) -> Iterator[tuple[slice, slice, object]]:
        folder = self.folder / digest_of({**self.identity, "pass": description,
                                          "work": fingerprint(work)})
        folder.mkdir(parents=True, exist_ok=True)

        def kept(rows: slice, cols: slice) -> Path:
            return folder / f"{rows.start}-{cols.start}{SUFFIX}"

        remaining = []
        for rows, cols in grid:
            try:
                result = direct_file.load(kept(rows, cols))
            except (FileNotFoundError, FormatError):     # not kept, or damaged: fit again
                remaining.append((rows, cols))
                continue
            self.restored += 1
            yield rows, cols, result
        # a background thread writes the tiles while the fit goes on; at most
        # PENDING_WRITES results wait for it, so that memory stays bounded
        with BackgroundThread(WRITER) as writer:
            pending: deque[Future] = deque()
            for rows, cols, result in self.inner.map(run, work, description, remaining):
                while len(pending) >= PENDING_WRITES:
                    pending.popleft().result()
                pending.append(writer.submit(_keep, kept(rows, cols), result))
                self.computed += 1
                yield rows, cols, result
            for write in pending:
                write.result()

    def remove(self) -> None:
        """Forget every kept tile (the output they were for is written)."""
        shutil.rmtree(self.folder, ignore_errors=True)

    def remove_if_unused(self) -> None:
        """Remove the folder of a fit that failed before any tile was kept, so that it leaves
        nothing behind (one that kept tiles keeps them for the next run)."""
        if self.computed == 0 and not any(self.folder.rglob(f"*{SUFFIX}")):
            shutil.rmtree(self.folder, ignore_errors=True)
