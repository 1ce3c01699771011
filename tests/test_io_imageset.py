"""UBO2003 / ATRIUM style image sets: names, decoding, directions and bad input."""

import io
import json
import zipfile

import numpy as np
import pytest
from PIL import Image

from btfcl.core.colorspace import srgb_to_linear
from btfcl.core.directions import ubo2003
from btfcl.core.errors import FormatError
from btfcl.io import open_btf
from btfcl.io.imageset import parse_angles, read_image_set
from btfcl.io.radiance import encode_hdr

ANGLES_V = [(0, 0), (15, 0), (15, 60), (30, 330)]
ANGLES_L = [(0, 0), (15, 120), (45, 20)]


def name(index, view, light, sep=" ", folder=True):
    stem = sep.join([f"{index:05d}", f"tl{light[0]:03d}", f"pl{light[1]:03d}",
                     f"tv{view[0]:03d}", f"pv{view[1]:03d}"])
    prefix = f"tv{view[0]:03d}_pv{view[1]:03d}/" if folder else ""
    return prefix + stem


def png_bytes(pixels, fmt="PNG"):
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format=fmt, quality=98)
    return buffer.getvalue()


def make_zip(path, rng, fmt="PNG", sep=" ", size=(5, 8)):
    expected = {}
    with zipfile.ZipFile(path, "w") as archive:
        index = 0
        for view in ANGLES_V:
            for light in ANGLES_L:
                pixels = rng.integers(0, 256, (*size, 3), dtype=np.uint8)
                if fmt == "JPEG":   # smooth content survives JPEG nearly unchanged
                    pixels[:] = rng.integers(40, 216, 3, dtype=np.uint8)
                suffix = ".png" if fmt == "PNG" else ".jpg"
                archive.writestr(name(index, view, light, sep) + suffix, png_bytes(pixels, fmt))
                expected[view, light] = srgb_to_linear(pixels / 255.0)
                index += 1
        archive.writestr("__MACOSX/._junk.png", b"not an image")
    return expected


def sorted_angles(angles):
    return sorted(angles)


@pytest.mark.parametrize("sep", [" ", "_"])
def test_ubo2003_style_png_zip(rng, tmp_path, sep):
    expected = make_zip(tmp_path / "m.zip", rng, sep=sep)
    btf = open_btf(tmp_path / "m.zip")
    assert btf.shape == (4, 3, 5, 8, 3)
    views = list(zip(btf.views.theta_deg, btf.views.phi_deg, strict=True))
    lights = list(zip(btf.lights.theta_deg, btf.lights.phi_deg, strict=True))
    assert views == sorted_angles(ANGLES_V) and lights == sorted_angles(ANGLES_L)
    data = btf.to_array()
    for v, view in enumerate(sorted_angles(ANGLES_V)):
        for li, light in enumerate(sorted_angles(ANGLES_L)):
            np.testing.assert_allclose(data[v, li], expected[view, light], atol=1e-6)
    assert btf.provenance["encoding"] == "srgb"


def test_jpeg_images_decode_to_linear(rng, tmp_path):
    expected = make_zip(tmp_path / "j.zip", rng, fmt="JPEG", size=(16, 16))
    data = open_btf(tmp_path / "j.zip").to_array()
    v, li = sorted_angles(ANGLES_V).index((15, 60)), sorted_angles(ANGLES_L).index((45, 20))
    np.testing.assert_allclose(data[v, li], expected[(15, 60), (45, 20)], atol=0.02)


def test_atrium_style_hdr_folder(rng, tmp_path):
    folder = tmp_path / "atrium"
    folder.mkdir()
    expected = {}
    for index, (view, light) in enumerate((v, lt) for v in ANGLES_V for lt in ANGLES_L):
        image = rng.uniform(0.01, 50.0, (6, 9, 3)).astype(np.float32)
        (folder / f"{name(index, view, light, '_', folder=False)}.hdr").write_bytes(
            encode_hdr(image))
        expected[view, light] = image
    btf = open_btf(folder)
    data = btf.to_array()
    v, li = sorted_angles(ANGLES_V).index((30, 330)), sorted_angles(ANGLES_L).index((15, 120))
    target = expected[(30, 330), (15, 120)]
    # RGBE keeps 8 bits of mantissa relative to each pixel's brightest channel
    assert np.all(np.abs(data[v, li] - target) <= target.max(axis=2, keepdims=True) / 128)
    assert btf.provenance["encoding"] == "linear"


def test_full_ubo2003_sampling_is_named(tmp_path):
    d = ubo2003()
    pixel = png_bytes(np.full((1, 1, 3), 128, np.uint8))
    folder = tmp_path / "full"
    folder.mkdir()
    for t in range(81):
        view = (int(d.theta_deg[t]), int(d.phi_deg[t]))
        (folder / (name(t, view, (0, 0), folder=False) + ".png")).write_bytes(pixel)
    btf = read_image_set(folder)
    assert btf.views.name == "ubo2003" and len(btf.lights) == 1


def test_names_are_parsed_from_the_end():
    assert parse_angles("a/b/00008 tl000 pl000 tv030 pv030.jpg") == ((30, 30), (0, 0))
    assert parse_angles("x_tv075_pv345_tl060_pl018.hdr") == ((75, 345), (60, 18))
    with pytest.raises(FormatError, match="cannot read the view and light angles"):
        parse_angles("tl000 pl000 tv030 pv030 extra.jpg")
    with pytest.raises(FormatError, match="cannot read the view and light angles"):
        parse_angles("image_0001.png")


def test_missing_duplicate_and_mismatched_images(rng, tmp_path):
    make_zip(tmp_path / "m.zip", rng)
    with zipfile.ZipFile(tmp_path / "m.zip") as archive:
        members = {n: archive.read(n) for n in archive.namelist()}
    images = sorted(n for n in members if n.endswith(".png") and "MACOSX" not in n)

    def rewrite(target, entries):
        with zipfile.ZipFile(target, "w") as archive:
            for n, blob in entries.items():
                archive.writestr(n, blob)
        return target

    missing = rewrite(tmp_path / "missing.zip",
                      {n: b for n, b in members.items() if n != images[3]})
    with pytest.raises(FormatError, match="1 of 12 .* images are missing, for example view"):
        open_btf(missing)
    duplicate = rewrite(tmp_path / "dup.zip",
                        {**members, "copy/" + images[0].split("/")[-1]: members[images[0]]})
    with pytest.raises(FormatError, match="have the same view"):
        open_btf(duplicate)
    other = dict(members)
    other[images[5]] = png_bytes(np.zeros((2, 2, 3), np.uint8))
    with pytest.raises(FormatError, match=r"is 2 x 2 pixels but .* is 8 x 5"):
        open_btf(rewrite(tmp_path / "size.zip", other))
    other[images[5]] = b"\x89PNG broken"
    with pytest.raises(FormatError, match="cannot decode image"):
        open_btf(rewrite(tmp_path / "corrupt.zip", other))
    (tmp_path / "empty").mkdir()
    with pytest.raises(FormatError, match="no images"):
        open_btf(tmp_path / "empty")
    (tmp_path / "broken.zip").write_bytes(b"PK\x03\x04 not really")
    with pytest.raises(FormatError, match="not a readable zip"):
        open_btf(tmp_path / "broken.zip")


def test_directions_json_errors_and_cosine_flag(rng, tmp_path):
    folder = tmp_path / "exr"
    folder.mkdir()
    pixels = rng.integers(0, 256, (3, 4, 3), dtype=np.uint8)
    (folder / "a.png").write_bytes(png_bytes(pixels))
    (folder / "b.png").write_bytes(png_bytes(pixels))
    spec = {"cosine_in_data": False, "images": [
        {"file": "a.png", "view": [0, 0], "light": [0, 0]},
        {"file": "b.png", "view": [0, 0], "light": [60.5, 10]}]}
    (folder / "directions.json").write_text(json.dumps(spec))
    data = open_btf(folder).to_array()
    np.testing.assert_allclose(data[0, 1], srgb_to_linear(pixels / 255) * np.cos(np.radians(60.5)),
                               rtol=1e-5)
    spec["images"][1]["file"] = "c.png"
    (folder / "directions.json").write_text(json.dumps(spec))
    with pytest.raises(FormatError, match="lists 'c.png', which is not in"):
        open_btf(folder)
    spec["images"][1] = {"file": "b.png", "view": [0]}
    (folder / "directions.json").write_text(json.dumps(spec))
    with pytest.raises(FormatError, match="each entry of 'images' needs"):
        open_btf(folder)
    (folder / "directions.json").write_text("{")
    with pytest.raises(FormatError, match="not valid JSON"):
        open_btf(folder)


def test_a_zip_entry_without_a_name_is_a_clear_error(tmp_path):
    """A damaged central directory whose entry has an empty name (ZipInfo.is_dir would raise
    IndexError on it) reads as an archive without images."""
    import struct

    path = tmp_path / "damaged.zip"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("tv000_pv000_tl000_pl000.png", b"not an image")
    data = bytearray(path.read_bytes())
    entry = data.rfind(b"PK\x01\x02")
    length = struct.unpack_from("<H", data, entry + 28)[0]
    data[entry + 28:entry + 30] = struct.pack("<H", 0)
    del data[entry + 46:entry + 46 + length]
    end = data.rfind(b"PK\x05\x06")
    size = struct.unpack_from("<I", data, end + 12)[0]
    data[end + 12:end + 16] = struct.pack("<I", size - length)
    path.write_bytes(data)
    with pytest.raises(FormatError, match="damaged.zip"):
        open_btf(path)
