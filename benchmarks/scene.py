"""A scene build that skips what the scene does not need, against fitting everything at full
resolution and with every direction: time, texture size and eps on the scene's directions;
then a rebuild after editing one material and a rebuild with nothing changed."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from benchmarks.common import fit_flags, run_measured
from btfcl.core.metrics import evaluate
from btfcl.models import load_model
from btfcl.scene.build import SceneBuild
from btfcl.scene.directions import restricted
from btfcl.scene.manifest import Synthetic, read_scene
from btfcl.scene.sources import scene_btf

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "scene" / "scene.toml"


def _build(manifest: Path, output: Path) -> tuple[dict, float]:
    measured = run_measured(["build", str(manifest), "-o", str(output), "--json"])
    return json.loads(measured.stdout), measured.seconds


def _fits(summary: dict) -> int:
    return sum(1 for s in summary["steps"] if s["name"] == "fit" and s["note"] != "cached")


def _everything(manifest: Path, chosen: dict, scratch: Path) -> tuple[float, int, dict]:
    """Every listed material fitted at full resolution with every direction (the model the
    scene build chose, or the one given); eps measured on what the scene uses."""
    scene = read_scene(manifest)
    seconds, stored, eps = 0.0, 0, {}
    text = manifest.read_text()
    every = read_scene(_write(scratch / "every.toml", text.replace("uses = [", "# uses = [")))
    builder = SceneBuild(scene, scratch / "plans", log=lambda line: None)
    plans = {p.material.name: p for p in builder.plans}
    for material in every.materials:
        source = material.source
        assert isinstance(source, Synthetic)
        store = scratch / f"{material.name}.zarr"
        seconds += run_measured(["synth", source.name, "-o", str(store), "--size",
                                 str(source.size), "--seed", str(source.seed)]).seconds
        entry = chosen.get(material.name)
        model = entry["model"] if entry else material.model
        options = entry["parameters"] if entry else material.options
        flags = fit_flags(model, options)
        output = scratch / f"{material.name}-full"
        fit = run_measured(["fit", str(store), "--model", model, "-o", str(output), "--json",
                            *flags])
        seconds += fit.seconds
        stored += json.loads(fit.stdout)["stored_bytes"]
        plan = plans.get(material.name)
        if plan is not None:
            decoded = load_model(output).btf()
            seen = scene_btf(decoded, restricted(plan.views, plan.view_indices),
                             plan.view_indices, restricted(plan.lights, plan.light_indices),
                             plan.light_indices, plan.resolution,
                             plan.material.colour == "luminance")
            eps[material.name] = evaluate(seen, builder.scene_data(plan),
                                          ciede2000=False).eps_avg
    return seconds, stored, eps


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _table(manifest: Path, title: str, scratch: Path) -> list[str]:
    output = scratch / "scene"
    first, first_s = _build(manifest, output)
    names = list(first["materials"])
    edited = _write(scratch / "edited.toml",
                    manifest.read_text().replace("options = { lobes = 2 }",
                                                 "options = { lobes = 1 }"))
    changed, changed_s = _build(edited, output)
    again, again_s = _build(edited, output)
    full_s, full_bytes, full_eps = _everything(manifest, first["materials"], scratch)

    def row(label: str, seconds: float, eps: dict, stored: int, fits: int) -> str:
        errors = " / ".join(f"{eps[n]:.4f}" for n in names)
        return f"| {label} | {seconds:.1f} | {fits} | {stored / 2**20:.2f} | {errors} |"

    def stored(summary: dict) -> int:
        return sum(m["stored_bytes"] for m in summary["materials"].values())

    def errors(summary: dict) -> dict:
        return {n: m["eps_avg"] for n, m in summary["materials"].items()}

    chosen = ", ".join(f"{n} {m['model']} ({m['reason']})"
                       for n, m in first["materials"].items())
    return [
        f"## Scene build: {title}", "",
        "`btfcl build` of the example scene (four synthetic materials used at low "
        "resolution, two under fixed lamps, one seen only from the front, one listed but "
        "unused) against fitting every listed material at full resolution with every "
        "direction (`btfcl synth` + `btfcl fit`, the models the scene build chose). eps is "
        "measured on what the scene uses: at its resolution, over the measured directions its "
        "directions are blended from (the full fit decoded there and area-filtered). Each "
        "build is `btfcl build --json` in its own process; times include rendering the "
        "synthetic sources.", "",
        f"Chosen: {chosen}.", "",
        f"| build | wall s | fits | texture MiB | eps avg on the scene ({' / '.join(names)}) |",
        "|---|---|---|---|---|",
        row("scene build, first", first_s, errors(first), stored(first), _fits(first)),
        row("after editing one material (frame: 2 lobes -> 1)", changed_s,
            errors(changed), stored(changed), _fits(changed)),
        row("rebuild, nothing changed", again_s, errors(again), stored(again),
            _fits(again)),
        row("everything at full data and directions", full_s, full_eps, full_bytes,
            len(first["materials"]) + len(first["unused"])),
        "",
        f"The first scene build took {first_s:.0f} s against {full_s:.0f} s for fitting "
        f"everything ({full_s / first_s:.1f}x; the scene build's time includes auto's trial "
        "fits, while the full fits reuse its choices) and wrote "
        f"{full_bytes / max(stored(first), 1):.1f}x fewer texture bytes; the rebuild with "
        f"nothing changed took {first_s / again_s:.0f}x less time than the first build.", ""]


def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines of the scene-build benchmark (quick: the example at a quarter size)."""
    with tempfile.TemporaryDirectory() as scratch:
        manifest, title = EXAMPLE, "`examples/scene/scene.toml`"
        if quick:
            text = EXAMPLE.read_text().replace("size = 64", "size = 16")
            text = text.replace("resolution = 32", "resolution = 8")
            text = text.replace("resolution = 16", "resolution = 8")
            manifest = _write(Path(scratch) / "scene.toml", text)
            title += " at a quarter size (sources 16², used at 8²)"
        return _table(manifest, title, Path(scratch))
