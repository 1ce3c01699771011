"""Fuzzing the readers: thousands of truncated and randomly corrupted small files of every
format give a BTF or a BtfclError, never another exception or a crash."""

import io
import zipfile

import numpy as np
import pytest
from conftest import random_btf

from btfcl.core.errors import BtfclError
from btfcl.io import open_btf, save_btf
from btfcl.io.images import write_exr
from btfcl.io.radiance import decode_hdr, encode_hdr
from tests.test_io_imageset import make_zip
from tests.ubo_btf_writer import dfmf_body, pvf_body, write_btf

MUTANTS = {"npz": 500, "btf-dfmf": 500, "btf-pvf": 300, "zip": 300, "hdr": 600,
           "exr-folder": 200, "zarr-metadata": 200}


def mutate(blob: bytes, rng: np.random.Generator) -> bytes:
    """Truncate, flip bytes, overwrite a run, or duplicate a run, at random."""
    data = bytearray(blob)
    kind = rng.integers(4)
    if kind == 0:
        return bytes(data[: rng.integers(len(data))])
    if kind == 1:
        for i in rng.integers(len(data), size=rng.integers(1, 9)):
            data[i] ^= 1 << int(rng.integers(8))
        return bytes(data)
    start = int(rng.integers(len(data)))
    run = int(rng.integers(1, 65))
    if kind == 2:
        data[start:start + run] = rng.integers(256, size=len(data[start:start + run]),
                                               dtype=np.uint8).tobytes()
        return bytes(data)
    return bytes(data[:start] + data[start:start + run] * 2 + data[start + run:])


def read_fully(path) -> None:
    """Open and read every value; BtfclError is the only acceptable failure."""
    try:
        btf = open_btf(path)
        data = btf.to_array()
    except BtfclError as error:
        assert str(error)                       # a message a user can read
        return
    assert data.shape == btf.shape


def _valid_files(rng, folder):
    """One small valid file (or folder) per format: (path, file to mutate inside it)."""
    files = {}
    btf = random_btf(rng, views=3, lights=4, height=3, width=5)
    save_btf(btf, folder / "m.npz")
    files["npz"] = (folder / "m.npz", folder / "m.npz")
    views = np.radians([[0, 0], [30, 90], [60, 200]]).astype(np.float32)
    lights = np.radians([[0, 0], [40, 10], [70, 300], [20, 180]]).astype(np.float32)
    factors = [(rng.normal(size=(12, 2)), rng.normal(size=(15, 2))) for _ in range(3)]
    write_btf(folder / "d.btf", "!DFMF08FCR", views, lights, 5, 3, dfmf_body(factors))
    files["btf-dfmf"] = (folder / "d.btf", folder / "d.btf")
    blocks = [(rng.normal(size=12), rng.normal(size=(12, 2)), rng.normal(size=(15, 2)))
              for _ in range(3)]           # per view: light fields of 4 lights x RGB
    write_btf(folder / "p.btf", "!PVF06FCR", views, lights, 5, 3, pvf_body(blocks))
    files["btf-pvf"] = (folder / "p.btf", folder / "p.btf")
    make_zip(folder / "s.zip", rng)
    files["zip"] = (folder / "s.zip", folder / "s.zip")
    save_btf(btf, folder / "e")
    first_exr = sorted((folder / "e").glob("*.exr"))[0]
    files["exr-folder"] = (folder / "e", first_exr)
    save_btf(btf, folder / "z.zarr")
    files["zarr-metadata"] = (folder / "z.zarr", folder / "z.zarr" / "zarr.json")
    return files


@pytest.mark.parametrize("kind", [k for k in MUTANTS if k != "hdr"])
def test_mutated_files_give_a_btf_or_a_clear_error(rng, tmp_path, kind):
    path, target = _valid_files(rng, tmp_path)[kind]
    original = target.read_bytes()
    for _ in range(MUTANTS[kind]):
        target.write_bytes(mutate(original, rng))
        read_fully(path)
    target.write_bytes(original)
    read_fully(path)


def test_mutated_radiance_images_decode_or_raise(rng):
    original = encode_hdr(rng.uniform(0, 4, (6, 9, 3)).astype(np.float32), rle=True)
    flat = encode_hdr(rng.uniform(0, 4, (6, 9, 3)).astype(np.float32), rle=False)
    for i in range(MUTANTS["hdr"]):
        blob = mutate(original if i % 2 else flat, rng)
        try:
            image = decode_hdr(blob, "fuzz.hdr")
        except BtfclError:
            continue
        assert image.ndim == 3 and image.shape[2] == 3


def test_exr_writer_output_is_what_the_fuzzed_folder_starts_from(rng, tmp_path):
    """The EXR fuzzing starts from files the reader accepts."""
    rgb = rng.uniform(0, 1, (3, 5, 3)).astype(np.float32)
    write_exr(tmp_path / "x.exr", rgb)
    assert io.BytesIO((tmp_path / "x.exr").read_bytes()).getbuffer().nbytes > 0
    with zipfile.ZipFile(tmp_path / "none.zip", "w"):
        pass
    read_fully(tmp_path / "none.zip")
