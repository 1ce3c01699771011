"""One material fitted over a cluster's workers (``btfcl fit --cluster``): the fit driver
with its tiles as Dask tasks (:class:`btfcl.cluster.tiles.ClusterTiles`), the material read
by the workers from a chunked store, and every finished tile kept in a checkpoint beside
the output until the output is written (:mod:`btfcl.cluster.checkpoint`)."""

from __future__ import annotations

import shutil
from pathlib import Path

from btfcl.cluster.checkpoint import Checkpoint, checkpoint_folder, store_identity
from btfcl.cluster.connect import distributed
from btfcl.cluster.convert import convert_on_cluster
from btfcl.cluster.tiles import ClusterTiles
from btfcl.core.btf import Btf
from btfcl.core.digest import software_digest
from btfcl.io import convert, describe_format
from btfcl.io.store import is_url, read_store
from btfcl.models import fit_model, get_spec
from btfcl.models.registry import model_digest
from btfcl.output.model import ModelOutput, write_model


def scratch_store(output: Path) -> Path:
    """Where a source that is not a chunked store is converted to, beside the output (the
    workers must reach it too)."""
    return output.with_name(f".{output.name}.source.zarr")


def fit_on_cluster(model: str, btf: Btf, source: Path | str, output: Path,
                   client: distributed.Client, log=None, **options) -> tuple[ModelOutput, dict]:
    """Fit ``model`` to ``btf`` (opened from ``source``) with every pass's tiles on the
    workers of ``client``, write the output to ``output``, and return it with the
    checkpoint's counts ({"restored": tiles kept from an earlier run, "computed": tiles
    fitted by this one}). A store is read where it is; another format is first converted
    into a store beside ``output`` (on the workers where the format allows,
    :mod:`btfcl.cluster.convert`), removed when the fit ends. ``options`` are
    :func:`btfcl.models.fit_model`'s."""
    converted = None
    kind = describe_format(source)
    if kind != "store":
        converted = scratch_store(output)
        progress = options.get("progress", False)
        if kind == "model":            # decoded on the client
            convert(btf, converted, progress=progress)
        else:
            convert_on_cluster(Path(source), converted, client, progress)
    store = str(source) if is_url(source) else Path(converted or source).resolve()
    try:
        provenance = btf.provenance
        btf = read_store(store)
        if converted is not None:        # the output names the source, not its scratch copy
            btf.provenance = dict(provenance)
        spec = get_spec(model)
        options["tile_shape"] = (options.get("tile_shape")
                                 or btf.default_tile_shape(spec.fitter.tile_bytes))
        given = {k: v for k, v in options.items() if k in spec.option_names}
        identity = {"source": store_identity(store), "model": model,
                    "options": spec.check_options(given),
                    "tile_shape": list(options["tile_shape"]), "software": software_digest(),
                    "model_files": model_digest(model)}
        checkpoint = Checkpoint(ClusterTiles(client, str(store)), checkpoint_folder(output),
                                identity)
        try:
            result = fit_model(model, btf, executor=checkpoint, log=log, **options)
        except BaseException:
            checkpoint.remove_if_unused()
            raise
        write_model(result, output)
        checkpoint.remove()
        if log and checkpoint.restored:
            log(f"checkpoint: {checkpoint.restored} tiles restored, {checkpoint.computed} "
                "fitted")
        return result, {"restored": checkpoint.restored, "computed": checkpoint.computed}
    finally:
        if converted is not None:
            shutil.rmtree(converted, ignore_errors=True)
