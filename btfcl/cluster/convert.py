"""Converting a source the workers cannot read by tiles into a chunked store they can, with
the decoding itself spread over the workers where the format allows: an image set (a zip or
folder of images, an EXR folder) a view per task, a Bonn ``.btf`` a chunk-aligned tile per
task, each task writing its own chunks of the store; anything else (an npz, which is read
whole) on the client."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from tqdm import tqdm

from btfcl.cluster.connect import distributed
from btfcl.core.precision import data_values
from btfcl.io import convert, describe_format
from btfcl.io.imageset import ImageSet
from btfcl.io.store import StoreWriter, open_for_writing
from btfcl.io.ubo_btf import read_ubo_btf

TILE_CHUNKS = 4          # a Bonn .btf task converts 4 x 4 store chunks of texels


@lru_cache(maxsize=4)
def _image_set(source: str) -> ImageSet:
    """An image set opened once per worker process (its index parsed once)."""
    return ImageSet(source)


def convert_view(source: str, temporary: str, view: int) -> None:
    """On a worker: decode view ``view`` of the image set ``source`` into the store being
    written at ``temporary``."""
    slab = _image_set(source).view(view)
    data = open_for_writing(temporary)
    data[view] = data_values(slab, data.dtype == "float16", f"{source} view {view}")


def convert_tile(source: str, temporary: str, bounds: tuple[int, int, int, int]) -> None:
    """On a worker: decode the texels (rows, cols) = ``bounds`` of the Bonn ``.btf``
    ``source`` into the store being written at ``temporary``."""
    rows, cols = slice(*bounds[:2]), slice(*bounds[2:])
    tile = read_ubo_btf(source).read(rows, cols)
    data = open_for_writing(temporary)
    data[:, :, rows, cols, :] = data_values(tile, data.dtype == "float16", source)


def _wait(futures: list, description: str, progress: bool) -> None:
    """Wait for the tasks, failing with the first task's error."""
    with tqdm(total=len(futures), desc=description, unit="task", disable=not progress,
              leave=False) as bar:
        for _ in distributed.as_completed(futures, raise_errors=True):
            bar.update()


def convert_on_cluster(source: Path, target: Path, client: distributed.Client,
                       progress: bool = False) -> None:
    """Write the BTF at ``source`` as the chunked store ``target``, decoded on the workers
    where its format allows (module docstring); ``source`` and ``target`` must be paths the
    workers reach."""
    kind = describe_format(source)
    if kind in ("image-set", "exr-folder"):
        with ImageSet(source) as images, StoreWriter(
                target, images.shape, images.views, images.lights, images.value_scale,
                images.provenance) as writer:
            _wait([client.submit(convert_view, str(source), str(writer.temporary), v,
                                 pure=False) for v in range(images.shape[0])],
                  f"converting {source.name}", progress)
    elif kind == "ubo-btf":
        btf = read_ubo_btf(source)
        with StoreWriter(target, btf.shape, btf.views, btf.lights, btf.value_scale,
                         btf.provenance) as writer:
            rows, cols = writer.tile_shape
            grid = btf.tile_grid((rows * TILE_CHUNKS, cols * TILE_CHUNKS))
            _wait([client.submit(convert_tile, str(source), str(writer.temporary),
                                 (r.start, r.stop, c.start, c.stop), pure=False)
                   for r, c in grid], f"converting {source.name}", progress)
    else:
        convert(source, target, progress=progress)
