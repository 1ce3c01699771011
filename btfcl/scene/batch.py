"""``btfcl batch JOBS.toml``: many (material, model, options) fits, one after another in this
process or side by side on a Dask cluster, each job's failure reported with its cause while
the others go on (docs/cluster.md).

A jobs file lists ``[[jobs]]`` tables::

    [[jobs]]
    source = "stone.zarr"          # any BTF btfcl reads, relative to the file
    model = "laf"
    options = { lobes = 2 }        # the model's options (btfcl fit's), optional
    name = "stone-laf"             # optional: the source's stem and the model
    output = "fits/stone-laf"      # optional: OUTPUT/NAME
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from btfcl.core.atomic import check_output
from btfcl.core.errors import BtfclError
from btfcl.models import fit_model, get_spec, open_btf_or_model, specs
from btfcl.output.model import write_model
from btfcl.scene.manifest import MATERIAL_NAME, Locator, SceneError, read_toml

JOB_KEYS = {"name", "source", "model", "options", "output"}


@dataclass(frozen=True)
class Job:
    """One fit of a batch: its name, source, model, options (checked) and output folder."""

    name: str
    source: Path
    model: str
    options: dict
    output: Path
    line: int


@dataclass
class JobResult:
    """What became of a job: ``status`` "fitted" or "failed" (with ``error``), its seconds,
    the fit's eps and stored bytes."""

    job: Job
    status: str
    seconds: float
    eps_avg: float | None = None
    stored_bytes: int | None = None
    error: str = ""

    def to_dict(self) -> dict:
        return {"name": self.job.name, "model": self.job.model, "output": str(self.job.output),
                "status": self.status, "seconds": round(self.seconds, 3),
                "eps_avg": self.eps_avg, "stored_bytes": self.stored_bytes,
                "error": self.error}


def _job(entry, index: int, base: Path, output: Path, where: Locator) -> Job:
    where.check_entry(entry, index, JOB_KEYS, ("source", "model"), "a job")
    source = (base / str(entry["source"])).resolve()     # a missing one fails its job alone
    if entry["model"] not in specs():
        raise where.error(f"{entry['model']!r} is not one of {', '.join(specs())}", "model",
                          index)
    try:
        options = get_spec(entry["model"]).check_options(entry.get("options", {}))
    except BtfclError as error:
        raise where.error(str(error), "options", index) from None
    name = entry.get("name", f"{source.stem}-{entry['model']}")
    if not isinstance(name, str) or not MATERIAL_NAME.match(name):
        raise where.error(f"expected 1 to 64 letters, digits, '_' or '-', got {name!r}",
                          "name", index)
    target = base / entry["output"] if "output" in entry else output / name
    line = where.headers[index] if index < len(where.headers) else 0
    return Job(name, source, entry["model"], options, target.resolve(), line)


def read_jobs(path: str | Path, output: str | Path) -> list[Job]:
    """The jobs of a jobs file, their outputs under ``output`` unless they name one;
    SceneError with the line and key for anything that does not validate."""
    path = Path(path)
    text, data = read_toml(path)
    where = Locator(path, text, "jobs")
    unknown = sorted(set(data) - {"jobs"})
    if unknown:
        raise where.error("unknown table; a jobs file has [[jobs]]", unknown[0])
    entries = data.get("jobs")
    if not isinstance(entries, list) or not entries:
        raise SceneError(f"{path}: the file lists no [[jobs]]")
    jobs = [_job(e, i, path.parent, Path(output), where) for i, e in enumerate(entries)]
    names = [job.name for job in jobs]
    for i, job in enumerate(jobs):
        if job.name in names[:i]:
            raise where.error(f"{job.name!r} is listed twice", "name", i)
    return jobs


def _run(job: Job, fit: Callable[[Job], object]) -> JobResult:
    start = time.perf_counter()
    try:
        check_output(job.output, directory=True, reads=[job.source])
        output = fit(job)
    except (BtfclError, OSError) as error:
        return JobResult(job, "failed", time.perf_counter() - start, error=str(error))
    except Exception as error:      # a job's bug must not take the batch down with it
        cause = traceback.format_exception_only(error)[-1].strip()
        return JobResult(job, "failed", time.perf_counter() - start, error=cause)
    fit_report = output.manifest["fit"]
    return JobResult(job, "fitted", time.perf_counter() - start, fit_report["eps_avg"],
                     output.manifest["storage"]["stored_bytes"])


def run_batch(jobs: list[Job], client=None, device: str | None = None,
              log: Callable[[str], None] = lambda line: None,
              concurrent: int = 2) -> list[JobResult]:
    """Fit every job: in this process one after another (on ``device``), or with a Dask
    ``client`` up to ``concurrent`` jobs at once, their tiles on the cluster's workers. A
    failed job's cause is in its result; the other jobs go on."""
    from btfcl.compute.device import get_device

    if client is None:
        opened = get_device(device)

        def fit(job: Job):
            output = fit_model(job.model, open_btf_or_model(job.source), device=opened,
                               **job.options)
            write_model(output, job.output)
            return output
    else:
        from btfcl.cluster.fit import fit_on_cluster

        def fit(job: Job):
            return fit_on_cluster(job.model, open_btf_or_model(job.source), job.source,
                                  job.output, client, **job.options)[0]

    def one(job: Job) -> JobResult:
        log(f"{job.name}: {get_spec(job.model).label(job.options)} of {job.source.name}")
        result = _run(job, fit)
        log(f"{job.name}: {result.status} in {result.seconds:.1f} s"
            + (f" ({result.error})" if result.error else ""))
        return result

    if client is None:
        return [one(job) for job in jobs]
    with ThreadPoolExecutor(max_workers=max(1, concurrent)) as pool:
        return list(pool.map(one, jobs))


def format_results(results: list[JobResult]) -> str:
    """The batch's summary table, and the causes of failed jobs."""
    lines = ["| job | model | status | seconds | eps avg | MiB |", "|---|---|---|---|---|---|"]
    for r in results:
        eps = "" if r.eps_avg is None else f"{r.eps_avg:.4f}"
        size = "" if r.stored_bytes is None else f"{r.stored_bytes / 2**20:.2f}"
        lines.append(f"| {r.job.name} | {get_spec(r.job.model).label(r.job.options)} | "
                     f"{r.status} | {r.seconds:.1f} | {eps} | {size} |")
    failed = [r for r in results if r.status == "failed"]
    lines += [f"{r.job.name} failed: {r.error}" for r in failed]
    lines.append(f"{len(results) - len(failed)} of {len(results)} jobs fitted")
    return "\n".join(lines)
