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
