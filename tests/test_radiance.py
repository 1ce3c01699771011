import numpy as np
import pytest

from btfcl.core.errors import FormatError
from btfcl.io.radiance import decode_hdr, encode_hdr


@pytest.mark.parametrize("rle", [True, False])
@pytest.mark.parametrize("shape", [(1, 1), (3, 7), (13, 11), (5, 300)])
def test_round_trip_within_rgbe_precision(rng, rle, shape):
    image = rng.uniform(0, 1, (*shape, 3)) * 10.0 ** rng.uniform(-4, 4, (*shape, 1))
    image[0, : shape[1] // 2] = 0.25          # a run for the run-length coder
    back = decode_hdr(encode_hdr(image, rle=rle))
    assert back.shape == image.shape and back.dtype == np.float32
    assert np.all(np.abs(back - image) <= image.max(axis=2, keepdims=True) / 128 + 1e-30)


def test_exposure_header_is_undone(rng):
    image = rng.uniform(0.1, 1, (4, 9, 3))
    blob = encode_hdr(image).replace(b"FORMAT", b"EXPOSURE=2.0\nFORMAT", 1)
    back = decode_hdr(blob)
    assert np.all(np.abs(back - image / 2) <= image.max(axis=2, keepdims=True) / 2 / 128)


def test_corrupt_files_raise_format_errors(rng):
    blob = encode_hdr(rng.uniform(0, 1, (6, 20, 3)))
    with pytest.raises(FormatError, match="not a Radiance HDR"):
        decode_hdr(b"P6 something")
    with pytest.raises(FormatError, match="resolution"):
        decode_hdr(blob.replace(b"-Y 6 +X 20", b"+Y 6 +X 20"))
    for cut in range(40, len(blob) - 1, 7):
        with pytest.raises(FormatError):
            decode_hdr(blob[:cut])


def test_a_huge_declared_size_is_refused_before_allocating():
    blob = b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 999999999 +X 999999999\n" + bytes(64)
    with pytest.raises(FormatError, match=r"bad.hdr: declares 999999999 x 999999999 pixels, "
                                          r"which take at least \d+ bytes, but only 64"):
        decode_hdr(blob, "bad.hdr")
    flat = encode_hdr(np.ones((3, 5, 3)))         # width 5: flat scanlines of 4 bytes a pixel
    with pytest.raises(FormatError, match="declares 5 x 3 pixels, which take at least 60"):
        decode_hdr(flat[:-1])


@pytest.mark.parametrize("shape", [(4, 8), (3, 127), (2, 128), (2, 1000)])
def test_the_smallest_run_length_files_still_decode(shape):
    """A constant image is all runs: exactly the fewest bytes the size check allows."""
    image = np.full((*shape, 3), 0.5)
    blob = encode_hdr(image)
    np.testing.assert_array_equal(decode_hdr(blob), image.astype(np.float32))
    with pytest.raises(FormatError, match="declares"):
        decode_hdr(blob[:-1])
