"""BTFs stored as one image per (view, light) pair, in a folder or a zip archive.

This covers the Bonn UBO2003 (JPEG/PNG, sRGB) and ATRIUM (Radiance HDR) databases, whose file
names end with the four angles in integer degrees (``00008 tl000 pl000 tv030 pv030.jpg``), and
the plain EXR folder of any names listed in a ``directions.json`` (see docs/formats.md).
"""

from __future__ import annotations

import json
import re
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np
from tqdm import tqdm

from btfcl.core.atomic import Accepts, atomic_output, read_json_object, register_folder_kind
from btfcl.core.btf import Btf
from btfcl.core.directions import DirectionSet, identify
from btfcl.core.errors import DAMAGED_FILE_ERRORS, FormatError
from btfcl.io.images import IMAGE_SUFFIXES, decode_image, write_exr

DIRECTIONS_FILE = "directions.json"
_ANGLE_TOKEN = re.compile(r"(?:^|[ _\-])(tl|pl|tv|pv)[ _\-]?(\d+(?:\.\d+)?)(?=$|[ _\-])")
_TAIL = re.compile(r"[ _\-]*$")


@dataclass(frozen=True)
class ImageEntry:
    """One image of the set and the (theta, phi) in degrees of its view and light."""

    name: str
    view: tuple[float, float]
    light: tuple[float, float]


def parse_angles(name: str) -> tuple[tuple[float, float], tuple[float, float]]:
    """(view, light) angles from a name ending in ``tl<deg> pl<deg> tv<deg> pv<deg>``.

    The tokens may be separated by spaces, ``_`` or ``-`` and come in any order; folders in
    the name are ignored.
    """
    stem = PurePosixPath(name).stem
    tokens = list(_ANGLE_TOKEN.finditer(stem))[-4:]
    found = {m.group(1): float(m.group(2)) for m in tokens}
    if len(tokens) < 4 or set(found) != {"tl", "pl", "tv", "pv"} or _TAIL.fullmatch(
        stem[tokens[-1].end():]
    ) is None:
        raise FormatError(
            f"{name}: cannot read the view and light angles from the name; expected it to end "
            "with 'tl<deg> pl<deg> tv<deg> pv<deg>' (for example '00008 tl000 pl000 tv030 "
            f"pv030.jpg') or a {DIRECTIONS_FILE} beside the images"
        )
    return (found["tv"], found["pv"]), (found["tl"], found["pl"])


class _Collection:
    """The image files of a folder (recursively) or of a zip archive."""

    def __init__(self, path: Path):
        self.path = path
        if path.is_dir():
            self._zip = None
            self.names = sorted(
                p.relative_to(path).as_posix() for p in path.rglob("*") if p.is_file()
            )
        else:
            try:
                self._zip = zipfile.ZipFile(path)
            except DAMAGED_FILE_ERRORS as error:
                raise FormatError(f"{path}: not a readable zip archive ({error})") from None
            # a damaged central directory can hold an entry with an empty name, on which
            # ZipInfo.is_dir raises IndexError
            self.names = sorted(i.filename for i in self._zip.infolist()
                                if i.filename and not i.is_dir())
        self.names = [n for n in self.names if not _hidden(n)]

    def read(self, name: str) -> bytes:
        try:
            if self._zip is None:
                return (self.path / name).read_bytes()
            return self._zip.read(name)
        except DAMAGED_FILE_ERRORS as error:
            raise FormatError(f"{self.path}: cannot read {name} ({error})") from None

    def close(self) -> None:
        if self._zip is not None:
            self._zip.close()


def _hidden(name: str) -> bool:
    parts = PurePosixPath(name).parts
    return any(p.startswith(".") or p == "__MACOSX" for p in parts)


def _entries_from_json(collection: _Collection, json_name: str) -> tuple[list[ImageEntry],
                                                                         dict]:
    where = f"{collection.path}/{json_name}"
    try:
        spec = json.loads(collection.read(json_name))
        folder = str(PurePosixPath(json_name).parent)
        prefix = "" if folder == "." else folder + "/"
        entries = [
            ImageEntry(prefix + str(item["file"]),
                       (float(item["view"][0]), float(item["view"][1])),
                       (float(item["light"][0]), float(item["light"][1])))
            for item in spec["images"]
        ]
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise FormatError(f"{where}: not valid JSON ({error})") from None
    except (KeyError, TypeError, IndexError, ValueError) as error:
        raise FormatError(
            f"{where}: each entry of 'images' needs 'file', 'view': [theta, phi] and "
            f"'light': [theta, phi] in degrees ({type(error).__name__}: {error})"
        ) from None
    present = set(collection.names)
    for entry in entries:
        if entry.name not in present:
            raise FormatError(f"{where}: lists {entry.name!r}, which is not in {collection.path}")
    return entries, spec


def _entries(collection: _Collection) -> tuple[list[ImageEntry], dict]:
    """The images and their directions, and the ``directions.json`` contents ({} if none)."""
    json_names = [n for n in collection.names if PurePosixPath(n).name == DIRECTIONS_FILE]
    if len(json_names) > 1:
        raise FormatError(f"{collection.path}: several {DIRECTIONS_FILE} files: {json_names}")
    if json_names:
        return _entries_from_json(collection, json_names[0])
    images = [n for n in collection.names if PurePosixPath(n).suffix.lower() in IMAGE_SUFFIXES]
    if not images:
        raise FormatError(
            f"{collection.path}: no images ({', '.join(IMAGE_SUFFIXES)}) found"
        )
    return [ImageEntry(n, *parse_angles(n)) for n in images], {}


def _grid(entries: list[ImageEntry], where: Path,
          keep_order: bool) -> tuple[DirectionSet, DirectionSet, dict]:
    """Direction sets and the image of each (view, light) pair.

    Directions are sorted by (theta, phi), or with ``keep_order`` kept in the order of their
    first appearance (a ``directions.json`` fixes the order of the sets it describes).
    """
    def key(angle: tuple[float, float]) -> tuple[float, float]:
        return (round(angle[0], 6), round(angle[1] % 360.0, 6) if angle[0] != 0 else 0.0)

    def unique(keys) -> list:
        first_seen = list(dict.fromkeys(keys))
        return first_seen if keep_order else sorted(first_seen)

    views = unique(key(e.view) for e in entries)
    lights = unique(key(e.light) for e in entries)
    view_index = {v: i for i, v in enumerate(views)}
    light_index = {light: i for i, light in enumerate(lights)}
    grid: dict[tuple[int, int], str] = {}
    for entry in entries:
        pair = (view_index[key(entry.view)], light_index[key(entry.light)])
        if pair in grid:
            raise FormatError(
                f"{where}: {grid[pair]!r} and {entry.name!r} have the same view {entry.view} "
                f"and light {entry.light}"
            )
        grid[pair] = entry.name
    missing = [(v, li) for v in range(len(views)) for li in range(len(lights))
               if (v, li) not in grid]
    if missing:
        shown = ", ".join(f"view {views[v]} light {lights[li]}" for v, li in missing[:5])
        raise FormatError(
            f"{where}: {len(missing)} of {len(views) * len(lights)} (view, light) images are "
            f"missing, for example {shown}"
        )
    return (identify(*np.array(views).T), identify(*np.array(lights).T), grid)


class ImageSet:
    """An opened folder or zip of (view, light) images, decoded view by view on demand.

    Attributes
    ----------
    views, lights : DirectionSet
        Sorted by (theta, phi); the UBO2003 or UBO2014 set when the angles match one.
    shape : tuple
        (V, L, H, W, 3) of the decoded BTF.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.exists():
            raise FormatError(f"{self.path}: no such file or folder")
        self._collection = _Collection(self.path)
        entries, self.spec = _entries(self._collection)
        self.views, self.lights, self._grid = _grid(entries, self.path,
                                                    keep_order=bool(self.spec))
        first_name = self._grid[0, 0]
        try:
            first, self.encoding = decode_image(self._collection.read(first_name), first_name)
        except FormatError as error:
            raise FormatError(f"{self.path}: {error}") from None
        self.shape = (len(self.views), len(self.lights), *first.shape[:2], 3)
        self.value_scale = float(self.spec.get("value_scale", 1.0))
        self.provenance = {**self.spec.get("provenance", {}),
                           "format": "exr-folder" if self.spec else "image-set",
                           "path": str(self.path), "encoding": self.encoding,
                           "images": len(self._grid)}
        cosine_in_data = bool(self.spec.get("cosine_in_data", True))
        self._cosine = None if cosine_in_data else np.maximum(
            self.lights.vectors[:, 2], 0.0).astype(np.float32)

    def __enter__(self) -> ImageSet:
        return self

    def __exit__(self, *exc) -> None:
        self._collection.close()

    def _image(self, v: int, li: int) -> np.ndarray:
        name = self._grid[v, li]
        try:
            image, encoding = decode_image(self._collection.read(name), name)
        except FormatError as error:
            raise FormatError(f"{self.path}: {error}") from None
        if image.shape != self.shape[2:]:
            raise FormatError(
                f"{self.path}: {name} is {image.shape[1]} x {image.shape[0]} pixels but "
                f"{self._grid[0, 0]} is {self.shape[3]} x {self.shape[2]}"
            )
        if encoding != self.encoding:
            raise FormatError(f"{self.path}: {name} is {encoding} but the set is {self.encoding}")
        return image

    def view(self, v: int, slab: np.ndarray | None = None) -> np.ndarray:
        """The images of view ``v``, float32 of shape (L, H, W, 3) (into ``slab`` if given)."""
        slab = np.empty(self.shape[1:], dtype=np.float32) if slab is None else slab
        for li in range(self.shape[1]):
            slab[li] = self._image(v, li)
        if self._cosine is not None:
            slab *= self._cosine[:, None, None, None]
        return slab

    def view_slabs(self, progress: bool = False) -> Iterator[tuple[int, np.ndarray]]:
        """Yield (view index, float32 array of shape (L, H, W, 3)) for every view."""
        slab = np.empty(self.shape[1:], dtype=np.float32)
        with tqdm(total=self.shape[0], desc=f"reading {self.path.name}", unit="view",
                  disable=not progress, leave=False) as bar:
            for v in range(self.shape[0]):
                yield v, self.view(v, slab)
                bar.update()


def read_image_set(path: str | Path, progress: bool = False) -> Btf:
    """Read a folder or zip of (view, light) images into a :class:`Btf` held in memory."""
    with ImageSet(path) as image_set:
        data = np.empty(image_set.shape, dtype=np.float32)
        for v, slab in image_set.view_slabs(progress):
            data[v] = slab
        return Btf.from_array(data, image_set.views, image_set.lights,
                              value_scale=image_set.value_scale,
                              provenance=image_set.provenance)


def _is_integer(values: np.ndarray) -> bool:
    return bool(np.all(np.abs(values - np.round(values)) < 1e-9))


def image_name(view: tuple[float, float], light: tuple[float, float], index: int,
               angles_in_name: bool) -> str:
    """``00008 tl000 pl000 tv030 pv030.exr`` (UBO2003 style) or ``00008.exr``."""
    if angles_in_name:
        tv, pv, tl, pl = (round(float(a)) for a in (*view, *light))
        return f"{index:05d} tl{tl:03d} pl{pl:03d} tv{tv:03d} pv{pv:03d}.exr"
    return f"{index:05d}.exr"


@register_folder_kind
def _exr_folder(path: Path) -> Accepts | None:
    """An EXR folder btfcl wrote holds its ``directions.json`` and ``.exr`` images, and no
    folders."""
    index = read_json_object(path / DIRECTIONS_FILE)
    if index is None or index.get("written_by") != "btfcl":
        return None
    return lambda parts, is_dir: not is_dir and len(parts) == 1 and (
        parts[0] == DIRECTIONS_FILE or Path(parts[0]).suffix == ".exr")


def write_exr_folder(btf: Btf, path: str | Path, half: bool = False,
                     progress: bool = False) -> None:
    """Write one EXR per (view, light) pair plus a ``directions.json`` listing them all."""
    images = []
    data = btf.to_array()
    angles_in_name = all(_is_integer(np.concatenate([d.theta_deg, d.phi_deg]))
                         for d in (btf.views, btf.lights))
    with atomic_output(path, directory=True) as temporary:
        temporary.mkdir()
        bar = tqdm(total=data.shape[0] * data.shape[1], desc=f"writing {Path(path).name}",
                   unit="img", disable=not progress, leave=False)
        for v in range(data.shape[0]):
            view = (float(btf.views.theta_deg[v]), float(btf.views.phi_deg[v]))
            for li in range(data.shape[1]):
                light = (float(btf.lights.theta_deg[li]), float(btf.lights.phi_deg[li]))
                name = image_name(view, light, len(images), angles_in_name)
                write_exr(temporary / name, data[v, li], half=half)
                images.append({"file": name, "view": list(view), "light": list(light)})
                bar.update()
        bar.close()
        spec = {"written_by": "btfcl", "cosine_in_data": True, "value_scale": btf.value_scale,
                "provenance": btf.provenance, "images": images}
        (temporary / DIRECTIONS_FILE).write_text(json.dumps(spec, indent=1))
