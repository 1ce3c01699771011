"""Values kept past the page cache (btfcl.core.direct_file): what is read equals what was
written, on a file system with direct I/O and on one without it, and damage is named."""

import errno
import os

import numpy as np
import pytest

from btfcl.core import direct_file
from btfcl.core.errors import FormatError


def value(rng):
    """A tile result's kind of value: arrays of several dtypes, shapes and layouts (one
    larger than the staging buffer, one not contiguous), in a dict with plain values."""
    big = rng.normal(size=(3, direct_file.STAGING_BYTES // 8 + 123)).astype(np.float32)
    return {"big": big, "half": rng.normal(size=(7, 5)).astype(np.float16),
            "ids": rng.integers(0, 9, 1001, dtype=np.int64), "strided": big[:, ::3],
            "fortran": np.asfortranarray(rng.normal(size=(17, 4))), "empty": np.zeros((0, 3)),
            "name": "tile", "count": 3}


def assert_same(read, written):
    assert read.keys() == written.keys()
    for key, expected in written.items():
        if isinstance(expected, np.ndarray):
            assert read[key].dtype == expected.dtype and read[key].shape == expected.shape
            np.testing.assert_array_equal(read[key], expected)
        else:
            assert read[key] == expected


def test_values_read_back_as_written(rng, tmp_path):
    written = value(rng)
    direct_file.dump(written, tmp_path / "a.tile")
    assert os.path.getsize(tmp_path / "a.tile") % direct_file.BLOCK == 0
    assert_same(direct_file.load(tmp_path / "a.tile"), written)
    direct_file.dump({"small": np.arange(3)}, tmp_path / "a.tile")       # replaced
    np.testing.assert_array_equal(direct_file.load(tmp_path / "a.tile")["small"], np.arange(3))


def test_a_file_system_without_direct_io_gets_plain_writes(rng, tmp_path, monkeypatch):
    real_write = os.write
    direct = getattr(os, "O_DIRECT", 0)
    opened: list[bool] = []
    real_open = os.open

    def open_(path, flags, mode=0o777):
        opened.append(bool(flags & direct) if direct else False)
        return real_open(path, flags & ~direct if direct else flags, mode)

    def write(fd, data):         # a file system that opens direct descriptors, then refuses
        if opened[-1]:
            raise OSError(errno.EINVAL, "Invalid argument")
        return real_write(fd, data)

    monkeypatch.setattr(os, "open", open_)
    monkeypatch.setattr(os, "write", write)
    written = value(rng)
    direct_file.dump(written, tmp_path / "b.tile")
    assert opened == ([True, False] if direct else [False])
    monkeypatch.undo()
    assert_same(direct_file.load(tmp_path / "b.tile"), written)


@pytest.mark.parametrize("damage", ["magic", "truncated", "header", "no segments", "stream"])
def test_damaged_files_are_named(rng, tmp_path, damage):
    path = tmp_path / "c.tile"
    direct_file.dump(value(rng), path)
    data = bytearray(path.read_bytes())
    count = slice(len(direct_file.MAGIC), len(direct_file.MAGIC) + 8)
    if damage == "magic":
        data[:4] = b"XXXX"
    elif damage == "header":
        data[count] = (2**40).to_bytes(8, "little")
    elif damage == "no segments":
        data[count] = bytes(8)
    elif damage == "stream":                   # the pickle stream, the first segment
        data[direct_file.BLOCK:direct_file.BLOCK + 64] = bytes(64)
    else:
        data = data[:len(data) // 2]
    path.write_bytes(bytes(data))
    with pytest.raises(FormatError, match="c.tile"):
        direct_file.load(path)
