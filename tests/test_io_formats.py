"""Round trips and bad input for the npz container, the chunked store and EXR folders."""

import json
import zipfile

import numpy as np
import pytest

from btfcl.core.atomic import atomic_output
from btfcl.core.btf import Btf
from btfcl.core.errors import FormatError
from btfcl.core.metrics import NonFiniteError
from btfcl.io import convert, describe_format, open_btf, save_btf
from btfcl.io.chunk_reader import chunk_reader
from btfcl.io.npz import read_npz
from btfcl.io.store import read_store
from btfcl.models import fit_model
from tests.conftest import random_btf


@pytest.mark.parametrize("name", ["m.npz", "m.zarr", "m_exr"])
def test_round_trip_keeps_values_directions_and_metadata(rng, tmp_path, name):
    btf = random_btf(rng, 4, 5, 6, 7)
    btf.value_scale = 2.5
    save_btf(btf, tmp_path / name)
    back = open_btf(tmp_path / name)
    np.testing.assert_array_equal(back.to_array(), btf.to_array())
    assert back.views.same_as(btf.views) and back.lights.same_as(btf.lights)
    assert back.value_scale == 2.5
    assert back.provenance["origin"] == "random test data"
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]   # no temporary left


def test_half_precision_store_and_exr(rng, tmp_path):
    btf = random_btf(rng)
    for name in ("h.zarr", "h_exr"):
        save_btf(btf, tmp_path / name, half=True)
        np.testing.assert_allclose(open_btf(tmp_path / name).to_array(), btf.to_array(),
                                   rtol=1e-3, atol=1e-6)   # half: 11-bit mantissa


def test_store_reads_tiles_lazily_and_aligned(rng, tmp_path):
    btf = random_btf(rng, 3, 4, 70, 45)
    save_btf(btf, tmp_path / "s.zarr")
    store = read_store(tmp_path / "s.zarr")
    assert store.source.chunks == (32, 32)
    rows, _ = store.default_tile_shape()
    assert rows % 32 == 0 or rows == 70
    np.testing.assert_array_equal(store.read(slice(33, 69), slice(1, 44)),
                                  btf.to_array()[:, :, 33:69, 1:44])


def test_chunk_files_read_as_zarr_reads_them(rng, tmp_path):
    """A local store's tiles come from its chunk files (btfcl.io.chunk_reader): equal to
    zarr's own reads of any rectangle, whole chunks (decoded in place) and edge chunks
    included; a missing chunk reads as NaN,
    which the store names as missing; another codec reads through zarr."""
    import zarr

    btf = random_btf(rng, 3, 4, 70, 45)
    save_btf(btf, tmp_path / "s.zarr")
    store = read_store(tmp_path / "s.zarr")
    assert store.source.reader is not None
    array = zarr.open_group(str(tmp_path / "s.zarr"), mode="r")["data"]
    for _ in range(5):
        r0, c0 = rng.integers(0, 69), rng.integers(0, 44)
        rows = slice(int(r0), int(rng.integers(r0 + 1, 71)))
        cols = slice(int(c0), int(rng.integers(c0 + 1, 46)))
        np.testing.assert_array_equal(store.source.reader.read(rows, cols),
                                      array[:, :, rows, cols])
    for rows, cols in ((slice(32, 64), slice(0, 32)), (slice(64, 70), slice(32, 45))):
        np.testing.assert_array_equal(store.source.reader.read(rows, cols),
                                      array[:, :, rows, cols])
    (tmp_path / "s.zarr" / "data" / "c" / "2" / "0" / "1" / "0" / "0").unlink()
    with pytest.raises(FormatError, match=r"rows 32..63, cols 0..31: chunk data/c/2/0/1/0/0 "
                                          r"is missing \(an interrupted or damaged store\)"):
        read_store(tmp_path / "s.zarr").read(slice(32, 64), slice(0, 32))
    other = zarr.create_array(str(tmp_path / "z.zarr"), shape=(3, 4, 9, 7, 3),
                              chunks=(1, 4, 4, 4, 3), dtype="f4",
                              compressors=zarr.codecs.ZstdCodec())
    assert chunk_reader(other, True) is None
    zeros = zarr.create_array(str(tmp_path / "f.zarr"), shape=(3, 4, 9, 7, 3),
                              chunks=(1, 4, 4, 4, 3), dtype="f4", fill_value=0.0,
                              compressors=zarr.codecs.BloscCodec(cname="lz4"))
    assert chunk_reader(zeros, True) is None           # unwritten chunks there are 0, not NaN


def test_chunk_files_that_decode_short_or_slices_left_open(rng, tmp_path):
    """A chunk file holding a smaller Blosc frame is a damaged store, not stale values; open
    and negative slices read as through zarr."""
    btf = random_btf(rng, 2, 3, 40, 36)
    save_btf(btf, tmp_path / "s.zarr")
    store = read_store(tmp_path / "s.zarr")
    np.testing.assert_array_equal(store.read(slice(-5, None), slice(None, 7)),
                                  btf.to_array()[:, :, -5:, :7])
    from numcodecs import Blosc

    chunk = tmp_path / "s.zarr" / "data" / "c" / "1" / "0" / "0" / "1" / "0"
    chunk.write_bytes(Blosc(cname="lz4").encode(np.ones(100, "<f4")))   # a valid, short frame
    with pytest.raises(FormatError, match="decodes to 400 bytes"):
        read_store(tmp_path / "s.zarr").read(slice(0, 32), slice(32, 36))


def test_a_forked_process_reads_the_store_too(rng, tmp_path):
    """The chunk reader's threads do not survive a fork: the child starts its own."""
    import multiprocessing

    btf = random_btf(rng, 2, 3, 20, 20)
    save_btf(btf, tmp_path / "s.zarr")
    store = read_store(tmp_path / "s.zarr")
    store.read(slice(0, 20), slice(0, 20))                     # the parent's pool runs
    context = multiprocessing.get_context("fork")
    with context.Pool(1) as pool:
        total = pool.apply_async(_tile_sum, (store,)).get(timeout=60)
    assert total == pytest.approx(float(btf.to_array()[:, :, 0:8, 0:8].sum()))


def _tile_sum(store) -> float:
    return float(store.read(slice(0, 8), slice(0, 8)).sum())


def test_convert_between_all_writers(rng, tmp_path):
    btf = random_btf(rng)
    save_btf(btf, tmp_path / "a.npz")
    convert(tmp_path / "a.npz", tmp_path / "b_exr")
    convert(tmp_path / "b_exr", tmp_path / "c.zarr")
    convert(tmp_path / "c.zarr", tmp_path / "d.npz")
    np.testing.assert_array_equal(read_npz(tmp_path / "d.npz").to_array(), btf.to_array())


def test_npz_bad_input(rng, tmp_path):
    path = tmp_path / "bad.npz"
    np.savez(path, data=np.zeros((2, 3, 4, 4, 3)), views=np.zeros((2, 2)))
    with pytest.raises(FormatError, match="missing field.*lights"):
        read_npz(path)
    np.savez(path, data=np.zeros((2, 3, 4, 4, 3)), views=np.zeros((2, 2)),
             lights=np.array([[0, 0], [10, 0], [20, 5], [30, 0]]))
    with pytest.raises(FormatError, match=r"'data' has shape \(2, 3, 4, 4, 3\), expected \(2, 4"):
        read_npz(path)
    np.savez(path, data=np.zeros((2, 1, 4, 4, 3)), views=np.zeros((2, 2)),
             lights=np.array([[95.0, 0.0]]))
    with pytest.raises(FormatError, match="'lights'.*outside the upper hemisphere"):
        read_npz(path)
    np.savez(path, data=np.zeros((1, 1, 1, 1, 3), dtype=int), views=np.zeros((1, 2)),
             lights=np.zeros((1, 2)))
    with pytest.raises(FormatError, match="must be floating point"):
        read_npz(path)
    save_btf(random_btf(rng), path)
    path.write_bytes(path.read_bytes()[:300])
    with pytest.raises(FormatError, match="not a readable npz"):
        read_npz(path)


def test_store_bad_input(rng, tmp_path):
    save_btf(random_btf(rng), tmp_path / "s.zarr")
    meta = tmp_path / "s.zarr" / "zarr.json"
    spec = json.loads(meta.read_text())
    spec["attributes"]["version"] = 99
    meta.write_text(json.dumps(spec))
    with pytest.raises(FormatError, match="store version 99 is not supported"):
        read_store(tmp_path / "s.zarr")
    meta.write_text("{not json")
    with pytest.raises(FormatError, match="not a readable zarr store"):
        read_store(tmp_path / "s.zarr")


def test_unknown_formats_and_missing_paths(tmp_path):
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(FormatError, match="unknown BTF format '.txt'"):
        describe_format(tmp_path / "x.txt")
    with pytest.raises(FormatError, match="no such file"):
        open_btf(tmp_path / "nothing.npz")
    with pytest.raises(FormatError, match="cannot write '.png'"):
        save_btf(None, tmp_path / "x.png")


def test_failed_write_leaves_nothing_behind(tmp_path):
    target = tmp_path / "out.npz"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_output(target) as temporary:
        temporary.write_text("half")
        raise RuntimeError("interrupted")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.npz"]


def test_a_zip_of_exr_images_with_directions_json(rng, tmp_path):
    btf = random_btf(rng, 3, 4, 5, 6)
    save_btf(btf, tmp_path / "folder")
    with zipfile.ZipFile(tmp_path / "set.zip", "w") as archive:
        for p in (tmp_path / "folder").iterdir():
            archive.write(p, f"material/{p.name}")
    np.testing.assert_array_equal(open_btf(tmp_path / "set.zip").to_array(), btf.to_array())


def test_truncated_exr_image_in_a_folder(rng, tmp_path):
    save_btf(random_btf(rng, 2, 3, 4, 5), tmp_path / "f")
    victim = sorted((tmp_path / "f").glob("*.exr"))[2]
    victim.write_bytes(victim.read_bytes()[:100])
    with pytest.raises(FormatError, match=f"{victim.name}: cannot read OpenEXR image"):
        open_btf(tmp_path / "f")


@pytest.mark.parametrize("address", ["path", "url"])
def test_nan_samples_in_a_store_are_data_and_a_missing_chunk_an_error(rng, tmp_path, address):
    """A store keeps NaN and infinite samples, a chunk of nothing but NaN too, and reads
    them back as they were, through the chunk files or through zarr (a file:// URL); only a
    missing chunk file is a format error, naming the chunk."""
    btf = random_btf(rng, 2, 3, 40, 40)
    data = btf.to_array()
    data[1, :, 32:, 32:] = np.nan                          # chunk c/1/0/1/1/0: NaN only
    data[0, 2, 5, 7, 1] = np.inf
    save_btf(Btf.from_array(data, btf.views, btf.lights), tmp_path / "s.zarr")
    location = (tmp_path / "s.zarr").as_uri() if address == "url" else tmp_path / "s.zarr"
    np.testing.assert_array_equal(read_store(location).to_array(), data)
    with pytest.raises(NonFiniteError, match=r"texel \(row 5, col 7\), view 0, light 2"):
        fit_model("pca", read_store(location), components=2)
    (tmp_path / "s.zarr" / "data" / "c" / "1" / "0" / "1" / "1" / "0").unlink()
    with pytest.raises(FormatError, match=r"s.zarr: texels rows 32..39, cols 32..39: chunk "
                                          r"data/c/1/0/1/1/0 is missing"):
        read_store(location).read(slice(32, 40), slice(32, 40))
    # a store that does not say it wrote every chunk (an older btfcl's, another tool's):
    # a missing chunk is zarr's fill value, NaN
    without_mark(tmp_path / "s.zarr")
    np.testing.assert_array_equal(read_store(location).to_array(), data)


def test_a_store_chunked_otherwise_tells_nan_samples_from_missing_chunks(rng, tmp_path):
    """A store another tool wrote, two views and 4 x 4 texels to a chunk: read through zarr,
    its NaN samples are data and a missing chunk an error naming it."""
    import zarr

    btf = random_btf(rng, 3, 4, 9, 7)
    data = btf.to_array()
    data[2, 1, 8, 6, 2] = np.nan
    save_btf(btf, tmp_path / "s.zarr")
    attributes = dict(zarr.open_group(str(tmp_path / "s.zarr"), mode="r").attrs)
    group = zarr.open_group(str(tmp_path / "o.zarr"), mode="w")
    group.attrs.update(attributes)
    group.create_array("data", shape=data.shape, chunks=(2, 4, 4, 4, 3), dtype="f4",
                       fill_value=np.nan)[...] = data
    store = read_store(tmp_path / "o.zarr")
    assert store.source.reader is None                 # read through zarr
    np.testing.assert_array_equal(store.to_array(), data)
    (tmp_path / "o.zarr" / "data" / "c" / "1" / "0" / "2" / "1" / "0").unlink()
    with pytest.raises(FormatError, match="chunk data/c/1/0/2/1/0 is missing"):
        read_store(tmp_path / "o.zarr").to_array()
    without_mark(tmp_path / "o.zarr")
    data[2:, :, 8:, 4:] = np.nan
    np.testing.assert_array_equal(read_store(tmp_path / "o.zarr").to_array(), data)


def without_mark(path) -> None:
    """Remove the attribute by which a store says it wrote every chunk."""
    import zarr

    from btfcl.io.store import COMPLETE

    group = zarr.open_group(str(path), mode="r+")
    attributes = dict(group.attrs)
    del attributes[COMPLETE]
    group.attrs.put(attributes)
