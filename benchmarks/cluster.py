"""Fitting on a Dask cluster: one material fitted by one process against local clusters of 1
and 2 single-threaded workers (one PoCL compute unit each), the bytes that move between
client and workers and the time per task, and a batch of every synthetic material and
model on a local cluster against the same jobs one after another."""

from __future__ import annotations

import json
import math
import pickle
import tempfile
from functools import partial
from pathlib import Path

from benchmarks.common import PAPER_OPTIONS, fit_flags, run_measured
from btfcl.cluster.connect import connect
from btfcl.cluster.tiles import ClusterTiles
from btfcl.io import open_btf
from btfcl.models import fit_model, specs
from btfcl.synth.materials import material_names

ONE_UNIT = {"POCL_MAX_PTHREAD_COUNT": "1"}      # a PoCL device of one compute unit
FITS = {"laf": {"lobes": 2}, "pca": {"components": 16}}
# runs of each configuration, the best counting: PCA's minute-long runs vary by half from
# run to run on these virtual machines (fresh memory), LAF's long ones by a few per cent;
# the quick run's seconds-long fits once each
REPEATS = {"laf": 1, "pca": 3}
QUICK_REPEATS = {"laf": 1, "pca": 1}


class Counting(ClusterTiles):
    """ClusterTiles that count the pickled bytes of each pass's work (sent once to every
    worker) and of each tile's result (sent back to the client)."""

    def __init__(self, client, source: str):
        super().__init__(client, source)
        self.work_bytes: dict[str, int] = {}
        self.result_bytes: list[int] = []

    def map(self, run, work, description, grid):
        self.work_bytes[description] = len(pickle.dumps(work))
        for rows, cols, result in super().map(run, work, description, grid):
            self.result_bytes.append(len(pickle.dumps(result)))
            yield rows, cols, result


def _runs(count: int) -> str:
    return f"{count} run{'s' * (count > 1)}"


def _scaling(size: int, store: str, repeats: dict[str, int]) -> list[str]:
    lines = [f"## One material over a local cluster ({size}² texels, UBO2003)", "",
             f"Stone, {size}² texels, 81 x 81 directions, from a chunked store; each run is "
             "`btfcl fit` in its own process, its wall time including, for a cluster, "
             "starting the local cluster (`--cluster local:N`: N worker processes of one "
             "thread, each PoCL device of one compute unit). Each run has as many cores as "
             "units or workers (its affinity, which the cluster's processes inherit: the "
             "client and scheduler share the workers' cores, as every thread of one process "
             "shares its cores): *1 unit* is the single process on one core with "
             "`POCL_MAX_PTHREAD_COUNT=1`, *2 units* the single process on both cores, "
             "*1 worker* the whole cluster on one core, *2 workers* on both. Each time is "
             "the best of "
             f"{_runs(repeats['pca'])} for PCA, alternating with the other configurations "
             f"(fresh memory makes its runs vary by half here), of {_runs(repeats['laf'])} "
             "for LAF.", "",
             "| model | 1 unit s | 2 units s | 1 worker s | 2 workers s | 1 worker / 1 unit "
             "| 2 workers speed-up over 1 |", "|---|---|---|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as scratch:
        for model, options in FITS.items():
            flags = ["fit", store, "--model", model, *fit_flags(model, options), "-o"]
            runs = {"1u": ([*flags, f"{scratch}/{model}-1u"], ONE_UNIT, 1),
                    "2u": ([*flags, f"{scratch}/{model}-2u"], None, 2),
                    **{f"{n}w": ([*flags, f"{scratch}/{model}-{n}w", "--cluster",
                                  f"local:{n}"], None, n) for n in (1, 2)}}
            best = {name: math.inf for name in runs}
            for _ in range(repeats[model]):          # the runs alternate, the best counts
                for name, (command, env, cores) in runs.items():
                    best[name] = min(best[name], run_measured(command, env, cores).seconds)
            alone, both, one, two = (best[name] for name in ("1u", "2u", "1w", "2w"))
            lines.append(f"| {model.upper()} | {alone:.1f} | {both:.1f} | {one:.1f} | "
                         f"{two:.1f} | {one / alone:.2f} | {one / two:.2f} |")
    return [*lines, ""]


LIBRARY = {"materials": 100, "workers": 50, "texels": 400 * 400, "directions": 151}
# the phases of a fit that run in tile tasks on the workers (the others, PCA's eigenproblems
# and LPCA's seeding and Lloyd iterations on the training texels, run on the client)
TASK_PHASES = ("read", "fit", "gram", "projection", "error")
NETWORK_GIB_S = 1.0          # an assumed client link, for the estimate only


def _estimate(rows: list[dict]) -> list[str]:
    """The measured figures scaled to a 100-material UBO2014 library on 50 workers."""
    n, texels = LIBRARY["directions"], LIBRARY["texels"]
    lines = [f"Scaled to a library of {LIBRARY['materials']} UBO2014 materials ({texels} texels, "
             f"{n} x {n} directions) on {LIBRARY['workers']} workers (on paper: task time "
             "in proportion to texels x samples, the client's own phases left out; results "
             "per texel in proportion to the "
             "model's values per texel by the paper's rule at each shape; the client's link "
             f"assumed {NETWORK_GIB_S:g} GiB/s):", ""]
    for r in rows:
        spec, shape = specs()[r["model"]], r["shape"]
        wide = (n, n, 400, 400, 3)
        per_texel = (spec.storage(r["parameters"], wide)["paper_values_per_texel"]
                     / spec.storage(r["parameters"], shape)["paper_values_per_texel"])
        result_gib = r["result_bytes"] / (shape[2] * shape[3]) * per_texel * texels / 2**30
        samples = texels * n * n / (shape[2] * shape[3] * shape[0] * shape[1])
        unit_hours = r["worker_seconds"] * samples / 3600        # one material, one unit
        library_hours = unit_hours * LIBRARY["materials"] / LIBRARY["workers"]
        receive_hours = result_gib * LIBRARY["materials"] / NETWORK_GIB_S / 3600
        faster = library_hours / receive_hours
        limit = (f"workers {faster:.0f} times faster (GPUs) would make the client's link the "
                 "limit" if faster >= 1 else "the client's link is the limit already, "
                 f"{1 / faster:.1f} times the workers' time")
        lines.append(f"- {r['model'].upper()}: {result_gib:.2f} GiB of results per material; "
                     f"{unit_hours:.1f} h of one CPU compute unit per material, so "
                     f"{library_hours:.1f} h for the library on {LIBRARY['workers']} such "
                     f"workers, while receiving every result takes the client "
                     f"{receive_hours:.2f} h: {limit}.")
    return [*lines, ""]


def _traffic(size: int, store: str) -> list[str]:
    lines = [f"## What moves between client and workers ({size}² texels)", "",
             "Pickled bytes of each pass's work (sent once to every worker) and of the tile "
             "results (sent back), per material and per tile; the workers' seconds per task "
             "(the tile phases, "
             f"{', '.join(TASK_PHASES)}, summed over all tasks of all passes and divided by "
             "the main pass's tasks) and the client's own seconds (the other phases), on a "
             "local cluster of 2 workers with the default tiles. The material itself never "
             "moves: each worker reads its tiles from the store.", "",
             "| model | tiles | work sent MiB | results MiB | MiB per tile | s per task | "
             "client s |", "|---|---|---|---|---|---|---|"]
    btf = open_btf(store)
    measured = []
    with connect("local:2") as client:
        for model, options in PAPER_OPTIONS.items():
            counting = Counting(client, store)
            output = fit_model(model, btf, executor=counting, **options)
            tiles = len(btf.tile_grid(output.manifest["fit"]["tile_shape"]))
            seconds = output.manifest["fit"]["seconds"]
            worker_seconds = sum(v for k, v in seconds.items() if k in TASK_PHASES)
            client_seconds = sum(v for k, v in seconds.items() if k not in TASK_PHASES)
            results = sum(counting.result_bytes)
            measured.append({"model": model, "parameters": output.manifest["parameters"],
                             "shape": btf.shape, "result_bytes": results,
                             "worker_seconds": worker_seconds})
            lines.append(f"| {model.upper()} | {tiles} | "
                         f"{sum(counting.work_bytes.values()) / 2**20:.2f} | "
                         f"{results / 2**20:.1f} | {results / tiles / 2**20:.2f} | "
                         f"{worker_seconds / tiles:.2f} | {client_seconds:.1f} |")
    return [*lines, "", *_estimate(measured)]


def _batch(size: int, materials: list[str]) -> list[str]:
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        jobs = []
        for material in materials:
            store = folder / f"{material}.zarr"
            run_measured(["synth", material, "-o", str(store), "--size", str(size)])
            for model in specs():
                options = ", ".join(f"{k} = {v}" for k, v in PAPER_OPTIONS[model].items())
                jobs.append(f'[[jobs]]\nsource = "{store}"\nmodel = "{model}"\n'
                            f"options = {{ {options} }}\n")
        jobs_file = folder / "jobs.toml"
        jobs_file.write_text("\n".join(jobs))
        sequential = run_measured(["batch", str(jobs_file), "-o", str(folder / "one"),
                                   "--json"])
        spread = run_measured(["batch", str(jobs_file), "-o", str(folder / "two"), "--json",
                               "--cluster", "local:2", "--concurrent", "2"])
    fitted = sum(r["status"] == "fitted" for r in json.loads(spread.stdout))
    return [f"## A batch: {len(materials)} materials x {len(specs())} models "
            f"({size}² texels)", "",
            f"`btfcl batch` of {', '.join(materials)} with every model at the paper's "
            "settings: one after another in one process (both cores), and on a local cluster "
            "of 2 single-threaded workers with 2 jobs side by side.", "",
            "| run | jobs fitted | wall s |", "|---|---|---|",
            f"| one process | {len(jobs)} | {sequential.seconds:.1f} |",
            f"| local:2, --concurrent 2 | {fitted} | {spread.seconds:.1f} |", ""]


def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines of the cluster benchmarks."""
    lines = []
    with tempfile.TemporaryDirectory() as scratch:
        for size, part in ((16 if quick else 256,
                            partial(_scaling, repeats=QUICK_REPEATS if quick else REPEATS)),
                           (16 if quick else 64, _traffic)):
            store = str(Path(scratch) / f"stone{size}.zarr")
            if not Path(store).exists():
                run_measured(["synth", "stone", "-o", store, "--size", str(size)])
            lines += part(size, store)
    materials = material_names()[:1] if quick else material_names()
    return [*lines, *_batch(16 if quick else 32, materials)]
