"""The ``btfcl`` command line: devices, synth, info, show, fit, eval, convert, batch, build,
web."""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

import click

from btfcl.core.errors import BtfclError
from btfcl.core.precision import CHOOSABLE
from btfcl.synth.materials import material_names


def _progress(ctx: click.Context) -> bool:
    return not ctx.obj["quiet"] and sys.stderr.isatty()


def _fail(error: BtfclError) -> None:
    raise click.ClickException(str(error)) from None


STOPPING_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class _Terminated(SystemExit):
    """Raised in the main thread by SIGINT (Ctrl-C) or SIGTERM, so that the command unwinds
    and removes its partial outputs; its code is 128 + the signal."""


def _terminate(number: int, _frame) -> None:
    for stopping in STOPPING_SIGNALS:         # a second signal must not cut the clean-up short
        signal.signal(stopping, signal.SIG_IGN)
    raise _Terminated(128 + number)


class _Group(click.Group):
    """Turns btfcl's own errors into one-line messages instead of tracebacks."""

    def main(self, *args, **kwargs):
        try:
            return super().main(*args, **kwargs)
        except _Terminated as stop:
            # the partial outputs are gone; end at once: an OpenCL runtime's threads may
            # still be running, and C++ static destructors at a normal exit then abort the
            # process ("terminate called without an active exception")
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(stop.code)

    def invoke(self, ctx: click.Context):
        previous = {number: signal.signal(number, _terminate) for number in STOPPING_SIGNALS}
        try:
            return super().invoke(ctx)
        except BtfclError as error:
            _fail(error)
        except OSError as error:
            where = f"{error.filename}: " if error.filename else ""
            raise click.ClickException(f"{where}{error.strerror or error}") from None
        finally:
            for number, handler in previous.items():
                signal.signal(number, handler)


class _Location(click.ParamType):
    """An existing file or folder, or the URL of a chunked store (``s3://...``)."""

    name = "PATH|URL"

    def convert(self, value, param, ctx):
        if isinstance(value, Path) or "://" in str(value):
            return value
        path = Path(value)
        if not path.exists():
            self.fail(f"{value!r} does not exist", param, ctx)
        return path


_UNITS = {"": 1, "k": 2**10, "m": 2**20, "g": 2**30, "t": 2**40}


def _byte_size(text: str | None) -> int | None:
    """Bytes of a size such as 512M, 4G or 4GiB (binary units), or a plain count."""
    if text is None:
        return None
    number = text.strip().lower().removesuffix("ib").removesuffix("b")
    unit = number[-1:] if number[-1:] in _UNITS else ""
    try:
        value = float(number[: len(number) - len(unit)])
    except ValueError:
        raise click.BadParameter(f"{text!r}: expected a size such as 512M or 4G") from None
    if value < 0:
        raise click.BadParameter(f"{text!r}: a size cannot be negative")
    return int(value * _UNITS[unit])


def _tile_shape(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        rows, cols = (int(part) for part in text.lower().split("x"))
    except ValueError:
        rows = cols = 0
    if rows < 1 or cols < 1:
        raise click.BadParameter(f"{text!r}: expected ROWSxCOLS of at least 1 texel each, "
                                 "e.g. 16x64", param_hint="'--tile'")
    return rows, cols


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--device", envvar="BTFCL_DEVICE", default=None, metavar="DEVICE",
              help="OpenCL device: index from `btfcl devices`, PLATFORM:DEVICE, or part of its "
                   "name, optionally @cpu or @gpu for the launch profile (default: PoCL's CPU "
                   "device; env BTFCL_DEVICE).")
@click.option("-q", "--quiet", is_flag=True, help="No progress bars.")
@click.version_option(package_name="btfcl")
@click.pass_context
def main(ctx: click.Context, device: str | None, quiet: bool) -> None:
    """Measured-material (BTF) tools on OpenCL: synthesize, inspect, convert and evaluate BTFs,
    and fit the LAF, SLAF, RF, PCA and LPCA models for the GLSL runtime."""
    from btfcl.core.memory import reuse_freed_memory

    reuse_freed_memory()       # the command streams tiles: reuse their pages
    ctx.ensure_object(dict)
    ctx.obj.update(device=device, quiet=quiet)


@main.command()
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def devices(as_json: bool) -> None:
    """List OpenCL devices with version, compute units and fp64/fp16 support."""
    from btfcl.compute.device import (
        build_failure,
        find_cl_device,
        get_device,
        list_devices,
        selected_index,
    )
    from btfcl.core.errors import DeviceError

    found = list_devices()
    try:
        chosen = selected_index(click.get_current_context().obj["device"])
    except DeviceError as error:          # none compiles: list them, then say why
        chosen, unusable = -1, error
    else:
        unusable = None
    if as_json:
        click.echo(json.dumps([d.__dict__ for d in found], indent=2))
        return
    for d in found:
        marker = "*" if d.index == chosen else " "
        click.echo(f"{marker} {d.index}  {d.platform} / {d.name}  [{d.kind}]")
        click.echo(f"     {d.version}, {d.compute_units} compute units, "
                   f"{d.global_memory_bytes / 2**30:.1f} GiB, fp64 {'yes' if d.fp64 else 'no'}, "
                   f"fp16 {'yes' if d.fp16 else 'no'}")
        failure = build_failure(find_cl_device(str(d.index)))
        if failure is not None:
            click.echo(f"     cannot compile kernels: {failure}")
    if unusable is not None:
        raise unusable
    profile = get_device(click.get_current_context().obj["device"]).profile.name
    click.echo(f"* the device btfcl uses, with the {profile} launch profile "
               "(--device / BTFCL_DEVICE to change; SPEC@cpu or SPEC@gpu for the profile)")


@main.command()
@click.argument("name", type=click.Choice(material_names()))
@click.option("-o", "--output", "output", required=True, type=click.Path(path_type=Path),
              help="Output: .npz, .zarr (chunked store) or a folder name (EXR images).")
@click.option("--size", default=64, show_default=True, type=click.IntRange(1, 4096),
              help="Texels per side.")
@click.option("--directions", default="ubo2003", show_default=True,
              type=click.Choice(["ubo2003", "ubo2014"]), help="View and light sampling.")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(min=0),
              help="Seed of the material's maps.")
@click.option("--half", is_flag=True, help="Store half floats.")
@click.pass_context
def synth(ctx: click.Context, name: str, output: Path, size: int, directions: str, seed: int,
          half: bool) -> None:
    """Render a synthetic BTF of material NAME on OpenCL."""
    from btfcl.compute.device import get_device
    from btfcl.core.directions import named
    from btfcl.io import check_btf_output, save_btf
    from btfcl.io.store import StoreWriter
    from btfcl.synth.materials import material_maps
    from btfcl.synth.render import provenance, render_views, synthesize

    check_btf_output(output)
    device = get_device(ctx.obj["device"])
    d = named(directions)
    start = time.perf_counter()
    if output.suffix.lower() == ".zarr":
        shape = (len(d), len(d), size, size, 3)
        with StoreWriter(output, shape, d, d, provenance=provenance(name, size, seed),
                         dtype="float16" if half else "float32") as writer:
            render_views(material_maps(name, seed), size, d, d, writer.write_view, device,
                         _progress(ctx))
    else:
        btf = synthesize(name, size, d, d, seed, device, _progress(ctx))
        save_btf(btf, output, half=half, progress=_progress(ctx))
    click.echo(f"{name}: {size} x {size} texels, {len(d)} x {len(d)} directions ({directions})"
               f" on {device.info.name} in {time.perf_counter() - start:.1f} s -> {output}")


@main.command()
@click.argument("path", type=_Location())
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
@click.option("--no-stats", is_flag=True, help="Skip the pass over all values.")
@click.pass_context
def info(ctx: click.Context, path: Path, as_json: bool, no_stats: bool) -> None:
    """Describe a BTF or a fitted model: format, sizes, direction sets, value range."""
    from btfcl.cli.summary import (
        describe,
        format_description,
        format_model,
        format_texture_bytes,
    )
    from btfcl.io import describe_format
    from btfcl.models import open_btf_or_model
    from btfcl.output.model import read_manifest, texture_bytes

    manifest = read_manifest(path) if describe_format(path) == "model" else None
    textures = texture_bytes(path, manifest) if manifest is not None else None
    description = describe(open_btf_or_model(path, progress=_progress(ctx)), not no_stats,
                           _progress(ctx))
    description["path"] = str(path)
    if as_json:
        if manifest is not None:
            description["manifest"] = manifest
            description["texture_bytes"] = textures
        click.echo(json.dumps(description, indent=2))
        return
    click.echo(f"path        {path}")
    if manifest is not None:
        click.echo(format_model(manifest))
        click.echo(format_texture_bytes(textures, int(manifest["height"]) *
                                        int(manifest["width"])))
    click.echo(format_description(description))


@main.command()
@click.argument("path", type=_Location())
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path),
              help="Image to write: .png or .jpg (contact sheets also .pdf, .svg).")
@click.option("--view", default="0", show_default=True,
              help="View: an index (e.g. 12) or 'theta,phi' in degrees (e.g. 45,20).")
@click.option("--light", default="0", show_default=True,
              help="Light: an index or 'theta,phi' in degrees.")
@click.option("--sheet", is_flag=True,
              help="A contact sheet of 12 (view, light) pairs instead of one image.")
@click.option("--exposure", type=float, default=None,
              help="Multiply values by this before sRGB encoding (default: automatic).")
@click.pass_context
def show(ctx: click.Context, path: Path, output: Path, view: str, light: str, sheet: bool,
         exposure: float | None) -> None:
    """Write a tone-mapped image (or a contact sheet) of a BTF."""
    from btfcl.cli.preview import direction_index, save_contact_sheet, save_image
    from btfcl.models import open_btf_or_model

    btf = open_btf_or_model(path, progress=_progress(ctx))
    if sheet:
        used = save_contact_sheet(btf, output, exposure=exposure)
        click.echo(f"contact sheet of 12 (view, light) pairs, exposure x{used:.3g} -> {output}")
        return
    v = direction_index(view, btf.views, "view")
    li = direction_index(light, btf.lights, "light")
    used = save_image(btf, v, li, output, exposure)
    click.echo(f"view {v} ({btf.views.theta_deg[v]:g}, {btf.views.phi_deg[v]:g} deg), light {li}"
               f" ({btf.lights.theta_deg[li]:g}, {btf.lights.phi_deg[li]:g} deg), exposure "
               f"x{used:.3g} -> {output}")


def _either(names: list[str]) -> str:
    """``a``, ``a or b``, ``a, b or c``."""
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"


def model_options() -> list[click.Option]:
    """One option per model option name of the registered models (``--lobes``, ...): its
    type and range the loosest over the models that take it, its help naming each model's
    meaning and default; a model checks its own range when it fits."""
    from btfcl.models import specs

    taking: dict[str, list] = {}
    for spec in specs().values():
        for option in spec.options:
            taking.setdefault(option.name, []).append((spec.name, option))
    options = []
    for name, owners in taking.items():
        first = owners[0][1]
        low = min(o.low for _, o in owners)
        high = max(o.high for _, o in owners)
        bounds = {"min": low, "max": None if high == float("inf") else high}
        integers = all(o.kind is int for _, o in owners)     # a float for any: a float
        kind = click.IntRange(**bounds) if integers else click.FloatRange(**bounds)
        meanings: dict[tuple, list[str]] = {}       # models that agree share a clause
        for model, o in owners:
            meanings.setdefault((o.help, o.default), []).append(model)
        help_text = "; ".join(f"{', '.join(models)}: {meaning} (default {default:g})"
                              for (meaning, default), models in meanings.items())
        options.append(click.Option([first.flag, name], type=kind, default=None,
                                    help=help_text + "."))
    return options


class _ModelChoice(click.Choice):
    """The registered models' names, read when the command line is parsed."""

    def __init__(self):
        super().__init__([])

    @property
    def choices(self) -> list[str]:
        from btfcl.models import specs

        return list(specs())

    @choices.setter
    def choices(self, value) -> None:
        pass


class _FitCommand(click.Command):
    """``btfcl fit``, with an option for every registered model's options and the models
    named in ``--model``'s help."""

    def get_params(self, ctx: click.Context) -> list[click.Parameter]:
        from btfcl.models import specs

        params = super().get_params(ctx)
        model = next(p for p in params if p.name == "model_name")
        model.help = "Model to fit: " + ", ".join(f"{name} ({spec.title})"
                                                  for name, spec in specs().items()) + "."
        return params[:-1] + model_options() + params[-1:]     # --help stays last


@main.command(cls=_FitCommand)
@click.argument("source", type=_Location())
@click.option("--model", "model_name", required=True, type=_ModelChoice(),
              help="Model to fit.")
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path),
              help="Output folder (textures as EXR and manifest.json).")
@click.option("--precision", type=click.Choice(CHOOSABLE), default="auto",
              show_default=True,
              help="Texture precision (snorm8: 8-bit, PCA and LPCA; rgb9e5: shared-exponent "
                   "RGB colours and half-float lobes, lobe models only); auto: the fewest "
                   "bytes that add at most 1% to eps.")
@click.option("--tile", default=None, metavar="ROWSxCOLS", help="Texel tile size.")
@click.option("--mask-nonfinite", is_flag=True,
              help="Mask NaN and infinite samples instead of refusing the data: they are "
                   "filled and refitted (EM) and left out of eps.")
@click.option("--cluster", default=None, metavar="ADDRESS",
              help="Fit the tiles on a Dask cluster: a scheduler's address, or local / "
                   "local:N for N worker processes here (docs/cluster.md).")
@click.option("--mipmaps", is_flag=True,
              help="Add mip levels to the per-texel textures (docs/glsl-runtime.md).")
@click.option("--memory-budget", default=None, metavar="SIZE",
              help="Keep a material of at most SIZE (float32) in memory between the passes "
                   "of a fit that makes two (PCA, LPCA), reading it once (default 0: read "
                   "each pass).")
@click.option("--json", "as_json", is_flag=True, help="Print the fit summary as JSON.")
@click.pass_context
def fit(ctx: click.Context, source: Path, model_name: str, output: Path, precision: str,
        tile: str | None, mask_nonfinite: bool, cluster: str | None, mipmaps: bool,
        memory_budget: str | None, as_json: bool, **parameters) -> None:
    """Fit MODEL to the BTF at SOURCE and write its textures and manifest."""
    from btfcl.cli.summary import format_levels, format_lm
    from btfcl.compute.device import get_device
    from btfcl.core.atomic import check_output
    from btfcl.io.store import local_paths
    from btfcl.models import fit_model, get_spec, open_btf_or_model, specs
    from btfcl.output.model import write_model

    given = {k: v for k, v in parameters.items() if v is not None}
    for name in given:
        if name not in get_spec(model_name).option_names:
            takers = [m for m, spec in specs().items() if name in spec.option_names]
            raise click.UsageError(f"--{name.replace('_', '-')} applies to --model "
                                   f"{_either(takers)}")
    check_output(output, directory=True, reads=local_paths([source]))
    device = get_device(ctx.obj["device"])
    btf = open_btf_or_model(source, progress=_progress(ctx))
    log = None if ctx.obj["quiet"] or as_json else (lambda line: click.echo(line, err=True))
    start = time.perf_counter()
    options = dict(precision=precision, tile_shape=_tile_shape(tile), device=device,
                   progress=_progress(ctx), mipmaps=mipmaps, **given)
    if cluster and mask_nonfinite:
        raise click.UsageError("--mask-nonfinite fits in one process; leave out --cluster")
    if cluster and memory_budget is not None:
        raise click.UsageError("--memory-budget applies to a fit in this process: a "
                               "cluster's workers read their own tiles")
    if mipmaps and mask_nonfinite:
        raise click.UsageError("--mipmaps and --mask-nonfinite do not combine yet: fit the "
                               "levels of data without non-finite samples")
    if cluster:
        from btfcl.cluster.connect import connect
        from btfcl.cluster.fit import fit_on_cluster

        with connect(cluster, ctx.obj["device"], log=log or (lambda line: None)) as client:
            result, _ = fit_on_cluster(model_name, btf, source, output, client, log=log,
                                       **options)
    else:
        from btfcl.models.fitter import LocalTiles

        options["executor"] = LocalTiles(_byte_size(memory_budget) or 0)
        if mask_nonfinite:
            from btfcl.models.masked import fit_masked

            result = fit_masked(model_name, btf, log=log, **options)
        else:
            result = fit_model(model_name, btf, log=log, **options)
        write_model(result, output)
    manifest = result.manifest
    fit_report, storage = manifest["fit"], manifest["storage"]
    summary = {"model": model_name, "parameters": manifest["parameters"],
               "output": str(output), "device": device.info.label,
               "seconds": round(time.perf_counter() - start, 3),
               "phases": fit_report["seconds"],
               **{k: fit_report[k] for k in ("eps_avg", "eps_min", "eps_max", "rmse",
                                             "precision")},
               "paper_values_per_texel": storage["paper_values_per_texel"],
               "paper_bytes_per_texel": storage["paper_bytes_per_texel"],
               "stored_bytes": storage["stored_bytes"]}
    if "mip_levels" in fit_report:
        summary["mip_levels"] = fit_report["mip_levels"]
        summary["mip_level_bytes"] = storage["mip_level_bytes"]
    if "lm" in fit_report:
        summary["lm"] = fit_report["lm"]
    if "masked" in fit_report:
        summary["masked"] = fit_report["masked"]
    if as_json:
        click.echo(json.dumps(summary, indent=2))
        return
    parameters = ", ".join(f"{k}={v}" for k, v in manifest["parameters"].items())
    click.echo(f"{model_name} ({parameters}) -> {output} in {summary['seconds']:.1f} s")
    click.echo(f"eps avg / min / max  {fit_report['eps_avg']:.5g} / {fit_report['eps_min']:.5g}"
               f" / {fit_report['eps_max']:.5g} ({fit_report['precision']} textures)")
    click.echo(f"per texel            {storage['paper_values_per_texel']:.1f} values by the "
               f"paper's rule; {storage['stored_bytes'] / 2**20:.1f} MiB stored")
    if fit_report.get("mip_levels"):
        click.echo(format_levels(fit_report["mip_levels"], storage))
    if "lm" in fit_report:
        click.echo(format_lm(fit_report["lm"]))


@main.command(name="eval")
@click.argument("candidate", type=_Location())
@click.argument("reference", type=_Location())
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
@click.option("--error-map", type=click.Path(path_type=Path), default=None,
              help="Write the per-texel eps as .png (colour scale), .exr or .npy.")
@click.option("--no-ciede2000", is_flag=True, help="Skip the CIEDE2000 colour difference.")
@click.option("--tile", default=None, metavar="ROWSxCOLS", help="Texel tile size.")
@click.option("--mask-nonfinite", is_flag=True,
              help="Leave the reference's NaN and infinite samples out instead of refusing.")
@click.pass_context
def evaluate_command(ctx: click.Context, candidate: Path, reference: Path, as_json: bool,
                     error_map: Path | None, no_ciede2000: bool, tile: str | None,
                     mask_nonfinite: bool) -> None:
    """Compare CANDIDATE with REFERENCE: the paper's eps, RMSE, PSNR, CIEDE2000."""
    from btfcl.cli.preview import save_error_map
    from btfcl.core.metrics import evaluate
    from btfcl.models import open_btf_or_model

    start = time.perf_counter()
    report = evaluate(open_btf_or_model(candidate), open_btf_or_model(reference), _tile_shape(tile),
                      ciede2000=not no_ciede2000, progress=_progress(ctx),
                      masked=mask_nonfinite)
    if error_map is not None:
        save_error_map(report.eps_map, error_map, title=Path(str(candidate)).name)
    summary = {"candidate": str(candidate), "reference": str(reference), **report.to_dict(),
               "seconds": round(time.perf_counter() - start, 3)}
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    else:
        click.echo(f"{candidate} against {reference}")
        click.echo(report.table())
        if error_map is not None:
            click.echo(f"error map -> {error_map}")


@main.command()
@click.argument("source", type=_Location())
@click.argument("target", type=click.Path(path_type=Path))
@click.option("--half", is_flag=True, help="Store half floats.")
@click.pass_context
def convert(ctx: click.Context, source: Path, target: Path, half: bool) -> None:
    """Convert SOURCE to TARGET (.npz, .zarr, or a folder of EXR images)."""
    from btfcl.io import check_btf_output, describe_format
    from btfcl.io import convert as convert_btf
    from btfcl.models import load_model

    check_btf_output(target, reads=[source])
    if describe_format(source) == "model":
        source = load_model(source).btf()
    btf = convert_btf(source, target, half=half, progress=_progress(ctx))
    click.echo(f"{source} -> {target}: {btf.shape[0]} views x {btf.shape[1]} lights, "
               f"{btf.width} x {btf.height} texels")


@main.command()
@click.argument("jobs_file", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path),
              help="Folder of the jobs' outputs (a job may name its own).")
@click.option("--cluster", default=None, metavar="ADDRESS",
              help="Fit on a Dask cluster: a scheduler's address, or local / local:N.")
@click.option("--concurrent", type=click.IntRange(min=1), default=2, show_default=True,
              help="With --cluster: jobs fitted side by side.")
@click.option("--json", "as_json", is_flag=True, help="Print the results as JSON.")
@click.pass_context
def batch(ctx: click.Context, jobs_file: Path, output: Path, cluster: str | None,
          concurrent: int, as_json: bool) -> None:
    """Fit every job of JOBS_FILE (TOML, [[jobs]] with source, model, options): one after
    another, or side by side on a cluster; a failed job does not stop the others."""
    from btfcl.scene.batch import format_results, read_jobs, run_batch

    jobs = read_jobs(jobs_file, output)
    log = (lambda line: None) if ctx.obj["quiet"] or as_json else (
        lambda line: click.echo(line, err=True))
    if cluster:
        from btfcl.cluster.connect import connect

        with connect(cluster, ctx.obj["device"], log=log) as client:
            results = run_batch(jobs, client, log=log, concurrent=concurrent)
    else:
        results = run_batch(jobs, device=ctx.obj["device"], log=log)
    click.echo(json.dumps([r.to_dict() for r in results], indent=2) if as_json
               else format_results(results))
    if any(r.status == "failed" for r in results):
        ctx.exit(1)


@main.command()
@click.argument("manifest", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path),
              help="Output folder: scene.json, scene.glsl, materials/ (rebuilt in place).")
@click.option("--cache", "cache_dir", type=click.Path(path_type=Path), default=None,
              help="Cache folder of fits and trials (default: OUTPUT/.cache).")
@click.option("--plan-only", is_flag=True, help="Print the plan and stop (nothing is fitted).")
@click.option("--json", "as_json", is_flag=True,
              help="Print the build summary (scene.json's content), or the plan, as JSON.")
@click.option("--cluster", default=None, metavar="ADDRESS",
              help="Fit the materials' tiles on a Dask cluster (the cache must be on a file "
                   "system the workers reach).")
@click.option("--mipmaps", is_flag=True,
              help="Add mip levels to every material's per-texel textures.")
@click.pass_context
def build(ctx: click.Context, manifest: Path, output: Path, cache_dir: Path | None,
          plan_only: bool, as_json: bool, cluster: str | None, mipmaps: bool) -> None:
    """Build the scene MANIFEST (TOML): fit only what the scene needs, write its textures,
    scene.json and the trimmed scene.glsl."""
    from btfcl.scene.build import SceneBuild
    from btfcl.scene.manifest import read_scene
    from btfcl.scene.report import format_summary

    quiet = ctx.obj["quiet"] or as_json
    log = (lambda line: None) if quiet else (lambda line: click.echo(line, err=True))
    scene = read_scene(manifest)
    if plan_only or cluster is None:
        builder = SceneBuild(scene, output, cache_dir, ctx.obj["device"], log, _progress(ctx),
                             mipmaps=mipmaps)
        if plan_only:
            click.echo(json.dumps(builder.plan_summary(), indent=2) if as_json
                       else "\n".join(builder.plan_lines()))
            return
        if not as_json:
            click.echo("\n".join(builder.plan_lines()))
        summary = builder.run()
    else:
        from btfcl.cluster.connect import connect

        with connect(cluster, ctx.obj["device"], log=log) as client:
            builder = SceneBuild(scene, output, cache_dir, ctx.obj["device"], log,
                                 _progress(ctx), cluster=client, mipmaps=mipmaps)
            if not as_json:
                click.echo("\n".join(builder.plan_lines()))
            summary = builder.run()
    click.echo(json.dumps(summary, indent=2) if as_json else format_summary(summary))


@main.command()
@click.argument("sources", nargs=-1, required=True,
                type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path),
              help="Folder of the export (replaced if it is one).")
@click.option("--max-lights", type=click.IntRange(1, 64), default=8, show_default=True,
              help="Length of the mesh shaders' light list.")
@click.option("--filtering", type=click.Choice(
                  ["auto", "trilinear", "mipmap", "magnified", "bilinear", "nearest"]),
              default="auto", show_default=True,
              help="Texel filter of the mesh shaders: trilinear (bilinear where magnified, "
                   "mip-level taps along the pixel's footprint where minified), mipmap (the "
                   "same, nearest texels, each tap's level rounded down), magnified "
                   "(bilinear where magnified, no levels), bilinear everywhere, or nearest; "
                   "auto: trilinear for "
                   "materials fitted with --mipmaps, magnified for the others.")
def web(sources: tuple[Path, ...], output: Path, max_lights: int, filtering: str) -> None:
    """Export model outputs or scene builds (SOURCES) for WebGL2 hosts: raw texture files,
    materials.json and GLSL ES 3.0 shaders (examples/web renders them with three.js)."""
    from btfcl.core.atomic import check_output
    from btfcl.glsl.web import export_web
    from btfcl.scene.output import read_built_scene, read_scene_summary

    check_output(output, directory=True, reads=sources)
    outputs: dict[str, Path] = {}
    for source in sources:
        found = (read_built_scene(source)[1] if read_scene_summary(source)
                 else {source.resolve().name: source})
        for name, path in found.items():
            if name in outputs:
                raise BtfclError(f"two materials are named {name!r}; export them apart")
            outputs[name] = path
    index = export_web(outputs, output, max_lights, filtering)
    count = len(index["materials"])
    click.echo(f"{output}: {count} material{'s' * (count != 1)} "
               f"({', '.join(m['name'] + ' ' + m['model'] for m in index['materials'])}); "
               f"serve it with examples/web (docs/glsl-runtime.md, \"three.js\")")
