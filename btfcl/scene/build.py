"""``btfcl build``: plan a scene's work, do only what the plan needs, and write the scene.

Output folder::

    DIR/scene.json            materials, their textures and parameters (schema btfcl-scene)
    DIR/scene.glsl            the runtime code the scene's models reach (btfcl.glsl.library)
    DIR/materials/NAME/       each material's model output (manifest.json and textures)
    DIR/.cache/               content-addressed fits and trials (btfcl.scene.cache)

For every material the plan keeps the measured directions the scene reaches
(btfcl.scene.directions), filters the data down to the resolution the scene uses
(btfcl.scene.sources), chooses a model for ``auto`` (btfcl.scene.auto) and fits it, unless the
cache holds that exact result already.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from btfcl.compute.device import get_device
from btfcl.core.atomic import OutputError, atomic_output, is_own_folder
from btfcl.core.btf import Btf
from btfcl.core.digest import digest_of, software_digest
from btfcl.core.directions import DirectionSet, named
from btfcl.core.errors import BtfclError
from btfcl.glsl.library import scene_library, scene_macros
from btfcl.glsl.shader_cost import shader_cost
from btfcl.io import save_btf
from btfcl.models import fit_model, get_spec, open_btf_or_model
from btfcl.models.registry import model_digest
from btfcl.output.levels import level_count
from btfcl.output.model import (
    ModelOutput,
    read_manifest,
    read_textures,
    write_model,
)
from btfcl.scene import auto
from btfcl.scene.cache import Cache, copy_tree
from btfcl.scene.directions import restricted, used_indices
from btfcl.scene.manifest import MATERIAL_NAME, Material, Scene, SceneError, Synthetic
from btfcl.scene.output import (
    CACHE_DIR,
    LIBRARY_FILE,
    SCENE_FILE,
    SCENE_FORMAT,
    SCHEMA_VERSION,
    read_scene_summary,
)
from btfcl.scene.sources import scene_btf
from btfcl.synth.render import check_size, synthesize


@dataclass
class MaterialPlan:
    """What a material needs: its source, the directions and resolution the scene uses, and
    (once chosen) the model setting and the cache key of its fit."""

    material: Material
    views: DirectionSet                  # the source's measured sets
    lights: DirectionSet
    source_size: tuple[int, int]         # (height, width)
    data_digest: str
    view_indices: np.ndarray
    light_indices: np.ndarray
    resolution: tuple[int, int]
    model: str = ""
    options: dict = field(default_factory=dict)
    reason: str = ""
    trials: list[auto.Trial] = field(default_factory=list)
    left_out: dict[str, str] = field(default_factory=dict)    # auto candidates, and why
    mipmaps: bool = False                # the fit adds mip levels

    @property
    def scene_part(self) -> dict:
        """The part of the scene the fitted data depends on."""
        return {"resolution": list(self.resolution), "views": self.view_indices.tolist(),
                "lights": self.light_indices.tolist(), "colour": self.material.colour}

    @property
    def trials_key(self) -> str:
        return digest_of({"data": self.data_digest, "scene": self.scene_part,
                          "candidates": [c.__dict__ for c in auto.candidates()],
                          "software": software_digest(),
                          "models": {c.model: model_digest(c.model) for c in auto.candidates()}})

    @property
    def fit_key(self) -> str:
        return digest_of({"data": self.data_digest, "scene": self.scene_part,
                          "model": self.model, "options": self.options,
                          **({"mipmaps": True} if self.levelled else {}),
                          "software": software_digest(), "model_files": model_digest(self.model)})

    @property
    def levelled(self) -> bool:
        """Whether the fit has mip levels: asked for, at a resolution that has some."""
        return self.mipmaps and level_count(*self.resolution) > 0

    @property
    def samples(self) -> tuple[int, int]:
        """Values fitted (texels x directions pairs) for the scene, and in the full data."""
        h, w = self.resolution
        full = self.source_size[0] * self.source_size[1] * len(self.views) * len(self.lights)
        return h * w * len(self.view_indices) * len(self.light_indices), full

    @property
    def fitted_shape(self) -> tuple[int, int, int, int, int]:
        """(V, L, H, W, 3) of the data the scene fits."""
        return (len(self.view_indices), len(self.light_indices), *self.resolution, 3)


@dataclass
class Step:
    """One timed step of a build."""

    material: str
    name: str
    seconds: float
    note: str = ""


class SceneBuild:
    """Plans the build of ``scene`` into ``output`` on construction; :meth:`run` does it.

    ``device_spec`` names the OpenCL device (as ``btfcl --device`` does); the device is
    opened only when something is fitted or rendered; ``log`` receives progress lines; with
    ``mipmaps`` every material's fit adds its mip levels (:func:`btfcl.models.fit_model`).
    """

    def __init__(self, scene: Scene, output: str | Path, cache_dir: str | Path | None = None,
                 device_spec: str | None = None, log: Callable[[str], None] = print,
                 progress: bool = False, cluster=None, mipmaps: bool = False):
        self.start = time.perf_counter()
        self.mipmaps = mipmaps
        self.cluster = cluster
        self.scene = scene
        self.output = Path(output)
        _check_output(self.output)
        self.cache = Cache(cache_dir or self.output / CACHE_DIR)
        self.device_spec = device_spec
        self.log = log
        self.progress = progress
        self.steps: list[Step] = []
        self._operations: dict[str, int] = {}
        self._data: dict[str, Btf] = {}
        self.plans = [self._plan(material) for material in scene.materials]

    @cached_property
    def device(self):
        return get_device(self.device_spec)

    # -- planning --------------------------------------------------------------------------

    def _error(self, material: Material, message: str) -> SceneError:
        return SceneError(f"{self.scene.path}:{material.line}: material {material.name!r}: "
                          f"{message}")

    def _timed(self, material: str, name: str, note: str, start: float) -> None:
        self.steps.append(Step(material, name, time.perf_counter() - start, note))

    def _plan(self, material: Material) -> MaterialPlan:
        start = time.perf_counter()
        if isinstance(material.source, Synthetic):
            spec = material.source
            views = lights = named(spec.directions)
            size = (spec.size, spec.size)
            digest = digest_of({"synthetic": spec.__dict__, "software": software_digest()})
            try:
                check_size(spec.size)
            except BtfclError as error:
                raise self._error(material, f"source: {error}") from None
            note = f"synthetic {spec.name} {spec.size}^2, rendered only if a fit needs it"
        else:
            try:
                btf = open_btf_or_model(material.source)
            except BtfclError as error:
                raise self._error(material, f"source: {error}") from None
            views, lights, size = btf.views, btf.lights, (btf.height, btf.width)
            digest = self.cache.file_digest(material.source)
            note = f"{material.source.name} hashed"
        view_indices = used_indices(views, material.views)
        light_indices = used_indices(lights, material.lights)
        resolution = material.resolution or size
        if resolution[0] > size[0] or resolution[1] > size[1]:
            raise self._error(material, f"resolution {resolution[0]} x {resolution[1]} exceeds "
                              f"the source's {size[0]} x {size[1]} texels")
        plan = MaterialPlan(material, views, lights, size, digest, view_indices, light_indices,
                            resolution, mipmaps=self.mipmaps)
        if material.model != "auto":
            plan.model = material.model
            plan.options = get_spec(material.model).check_options(material.options)
            plan.reason = "given"
            try:
                get_spec(plan.model).check(plan.options, plan.fitted_shape)
            except BtfclError as error:
                raise self._error(material, f"with the directions the scene keeps: "
                                  f"{error}") from None
        self._timed(material.name, "plan", note, start)
        return plan

    def _cached(self, plan: MaterialPlan) -> bool:
        """Whether the cache holds the material's trials (auto) or its fit."""
        if plan.material.model == "auto":
            return self.cache.has("trials", plan.trials_key, ".json")
        return self.cache.has("fits", plan.fit_key)

    def plan_summary(self) -> dict:
        """The plan as JSON-ready data: per material what is kept and the cache's state."""
        materials = {}
        for p in self.plans:
            materials[p.material.name] = {
                "source_size": list(p.source_size), "resolution": list(p.resolution),
                "views": [len(p.view_indices), len(p.views)],
                "lights": [len(p.light_indices), len(p.lights)],
                "colour": p.material.colour, "samples": list(p.samples),
                "model": p.material.model, "options": p.options, "cached": self._cached(p)}
        return {"scene": self.scene.name, "output": str(self.output),
                "materials": materials, "unused": list(self.scene.unused)}

    def plan_lines(self) -> list[str]:
        """The plan as a person reads it: per material what is kept and what will be done."""
        count = len(self.plans)
        lines = [f"scene {self.scene.name}: {count} material{'s' * (count != 1)} -> "
                 f"{self.output}"]
        for name in self.scene.unused:
            lines.append(f"  {name}: not used by the scene, skipped")
        for p in self.plans:
            m = p.material
            used, full = p.samples
            if m.model == "auto":
                model = (f"auto ({len(auto.candidates())} candidates, "
                         f"{'trials cached' if self._cached(p) else 'trials'})")
            else:
                model = (f"{get_spec(p.model).label(p.options)} "
                         f"({'cached' if self._cached(p) else 'fit'})")
            lines.append(
                f"  {m.name}: {p.source_size[0]}x{p.source_size[1]} -> "
                f"{p.resolution[0]}x{p.resolution[1]} texels, views {len(p.view_indices)}/"
                f"{len(p.views)}, lights {len(p.light_indices)}/{len(p.lights)}, {m.colour}; "
                f"{used / full:.3%} of the data; {model}")
        return lines

    # -- running ---------------------------------------------------------------------------

    def scene_data(self, plan: MaterialPlan) -> Btf:
        """The material's data as the scene uses it (rendering a synthetic source)."""
        start = time.perf_counter()
        spec = plan.material.source
        if isinstance(spec, Synthetic):
            btf = synthesize(spec.name, spec.size, plan.views, plan.lights, spec.seed,
                             self.device)
            self._timed(plan.material.name, "render", f"synthetic {spec.name}", start)
        else:
            btf = open_btf_or_model(spec)
        return scene_btf(btf, restricted(plan.views, plan.view_indices), plan.view_indices,
                         restricted(plan.lights, plan.light_indices), plan.light_indices,
                         plan.resolution, plan.material.colour == "luminance")

    def _fit(self, btf: Btf, model: str, options: dict, quiet: bool = False,
             mipmaps: bool = False) -> ModelOutput:
        return fit_model(model, btf, device=self.device, log=None if quiet else self.log,
                         progress=self.progress and not quiet, mipmaps=mipmaps, **options)

    def _fit_on_cluster(self, plan: MaterialPlan, data: Btf) -> None:
        """The material's fit with its tiles on the cluster's workers, which read the scene's
        data from a store in the cache (written once per data and scene part)."""
        from btfcl.cluster.fit import fit_on_cluster

        store = self.cache.path("sources", digest_of({"data": plan.data_digest,
                                                      "scene": plan.scene_part}), ".zarr")
        if not store.exists():
            save_btf(data, store)
        fit_on_cluster(plan.model, data, store, self.cache.path("fits", plan.fit_key),
                       self.cluster, device=self.device, log=self.log,
                       progress=self.progress, mipmaps=plan.levelled, **plan.options)

    def _shader_operations(self, manifest: dict) -> int:
        key = f"{manifest['model']} {json.dumps(manifest['parameters'], sort_keys=True)}"
        if key not in self._operations:
            try:
                cost = shader_cost(manifest)
                self._operations[key] = cost.tex(1) + cost.alu(1)
            except BtfclError as error:      # no glslangValidator: ties go by bytes alone
                if not any(v == 0 for v in self._operations.values()):
                    self.log(f"shader costs not counted ({error})")
                self._operations[key] = 0
        return self._operations[key]

    def _loaded(self, plan: MaterialPlan) -> Btf:
        """The scene data of a material, prepared once for its trials and its fit."""
        if plan.material.name not in self._data:
            self._data[plan.material.name] = self.scene_data(plan)
        return self._data[plan.material.name]

    def _trials(self, plan: MaterialPlan) -> None:
        """Run (or read from the cache) the material's trials into ``plan``."""
        path = self.cache.path("trials", plan.trials_key, ".json")
        if path.exists():
            stored = json.loads(path.read_text())
            plan.trials = [auto.Trial(**t) for t in stored["trials"]]
            plan.left_out = stored["left_out"]
            self.steps.append(Step(plan.material.name, "trials", 0.0, "cached"))
            return
        self.log(f"{plan.material.name}: trial fits of {len(auto.candidates())} candidates")
        btf = self._loaded(plan)
        start = time.perf_counter()
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=path.parent) as scratch:

            def fit(sample: Btf, model: str, options: dict):
                folder = Path(scratch) / get_spec(model).label(options).replace(" ", "-")
                write_model(self._fit(sample, model, options, quiet=True), folder)
                manifest = read_manifest(folder)
                return manifest, read_textures(folder, manifest)

            plan.trials, plan.left_out = auto.run_trials(btf, *plan.resolution, fit,
                                                         self._shader_operations)
        for name, reason in plan.left_out.items():
            self.log(f"  {name} left out: {reason}")
        with atomic_output(path) as temporary:
            temporary.write_text(json.dumps({"trials": [t.to_dict() for t in plan.trials],
                                             "left_out": plan.left_out}, indent=1))
        self._timed(plan.material.name, "trials", f"{len(plan.trials)} candidates on a texel "
                    "subset", start)

    def _choose(self) -> None:
        """Settle every auto material's model: per material, then the scene's budget."""
        choices: dict[str, auto.Trial] = {}
        tried: dict[str, list[auto.Trial]] = {}
        for plan in self.plans:
            m = plan.material
            if m.model != "auto":
                continue
            self._trials(plan)
            tried[m.name] = plan.trials
            budget = None if m.budget_mib is None else m.budget_mib * 2**20
            choices[m.name], plan.reason = auto.choose(plan.trials, m.eps_target, budget)
        if self.scene.budget_mib is not None and choices:
            shared = auto.share_budget(choices, tried, self.scene.budget_mib * 2**20)
            for name, trial in shared.items():
                if trial is not choices[name]:
                    next(p for p in self.plans if p.material.name == name).reason = (
                        f"scene budget {self.scene.budget_mib:g} MiB: gave up trial eps "
                        f"{choices[name].eps_avg:.4f} -> {trial.eps_avg:.4f}")
            choices = shared
        for plan in self.plans:
            if plan.material.name in choices:
                chosen = choices[plan.material.name]
                plan.model = chosen.model
                plan.options = get_spec(chosen.model).check_options(chosen.options)

    def run(self) -> dict:
        """Build the scene; returns the summary also written to ``scene.json``."""
        self._choose()
        # every fit lands in the cache before the output changes, so a failed build leaves
        # the previous output as it was
        for plan in self.plans:
            name = plan.material.name
            if self.cache.has("fits", plan.fit_key):
                self.steps.append(Step(name, "fit", 0.0, "cached"))
                continue
            self.log(f"{name}: fitting {get_spec(plan.model).label(plan.options)}")
            data = self._loaded(plan)
            fit_start = time.perf_counter()
            if self.cluster is None:
                write_model(self._fit(data, plan.model, plan.options, mipmaps=plan.levelled),
                            self.cache.path("fits", plan.fit_key))
            else:
                self._fit_on_cluster(plan, data)
            self._data.pop(name, None)
            self._timed(name, "fit", "", fit_start)
        previous = (read_scene_summary(self.output) or {}).get("materials", {})
        entries = {}
        for plan in self.plans:
            name = plan.material.name
            target = self.output / "materials" / name
            if previous.get(name, {}).get("key") != plan.fit_key or not target.is_dir():
                export_start = time.perf_counter()
                copy_tree(self.cache.path("fits", plan.fit_key), target)
                self._timed(name, "export", "", export_start)
            entries[name] = self._entry(plan, read_manifest(target))
        warnings = self._remove_dropped(previous, entries) + self._over_budget(entries)
        for line in warnings:
            self.log(f"warning: {line}")
        models = {e["model"] for e in entries.values()}
        macros = scene_macros([read_manifest(self.output / e["path"])
                               for e in entries.values()])
        library = scene_library(models, macros, self.scene.name)
        with atomic_output(self.output / LIBRARY_FILE) as temporary:
            temporary.write_text(library)
        summary = {"format": SCENE_FORMAT, "schema_version": SCHEMA_VERSION,
                   "name": self.scene.name, "library": LIBRARY_FILE, "macros": macros,
                   "materials": entries, "unused": list(self.scene.unused),
                   "warnings": warnings,
                   "seconds": round(time.perf_counter() - self.start, 3),
                   "steps": [s.__dict__ for s in self.steps]}
        with atomic_output(self.output / SCENE_FILE) as temporary:
            temporary.write_text(json.dumps(summary, indent=1))
        return summary

    def _remove_dropped(self, previous: dict, entries: dict) -> list[str]:
        """Remove the output folders of materials an earlier build had and this one has not;
        one that holds files btfcl did not write is left in place, with a warning."""
        kept = []
        for name in previous:
            folder = self.output / "materials" / name
            if name in entries or not MATERIAL_NAME.match(name) or not folder.exists():
                continue
            if is_own_folder(folder):
                shutil.rmtree(folder, ignore_errors=True)
            else:
                kept.append(f"{folder} is no longer in the scene but holds files btfcl did not "
                            "write; left in place")
        return kept

    def _over_budget(self, entries: dict) -> list[str]:
        """Budgets the fitted textures exceed (auto predicts bytes from its trial fits, whose
        texture precision may differ from the full fit's). Budgets count level 0: the mip
        levels come on top."""
        lines = []
        automatic = [p.material for p in self.plans if p.material.model == "auto"]

        def level_zero(name: str) -> int:
            return entries[name]["stored_bytes"] - entries[name]["mip_level_bytes"]

        for m in automatic:
            stored = level_zero(m.name)
            if m.budget_mib is not None and stored > m.budget_mib * 2**20:
                lines.append(f"{m.name}: {stored / 2**20:.3g} MiB of textures, over its budget "
                             f"of {m.budget_mib:g} MiB")
        total = sum(level_zero(m.name) for m in automatic)
        if self.scene.budget_mib is not None and total > self.scene.budget_mib * 2**20:
            lines.append(f"the auto materials take {total / 2**20:.3g} MiB, over the scene's "
                         f"budget of {self.scene.budget_mib:g} MiB")
        return lines

    def _entry(self, plan: MaterialPlan, manifest: dict) -> dict:
        fit, storage = manifest["fit"], manifest["storage"]
        used, full = plan.samples
        return {"path": f"materials/{plan.material.name}", "key": plan.fit_key,
                "model": plan.model, "parameters": manifest["parameters"],
                "function": get_spec(plan.model).glsl.function, "reason": plan.reason,
                "resolution": list(plan.resolution), "source_size": list(plan.source_size),
                "views": [len(plan.view_indices), len(plan.views)],
                "lights": [len(plan.light_indices), len(plan.lights)],
                "colour": plan.material.colour, "samples": [used, full],
                "eps_avg": fit["eps_avg"], "eps_min": fit["eps_min"],
                "eps_max": fit["eps_max"], "stored_bytes": storage["stored_bytes"],
                "mip_level_bytes": storage.get("mip_level_bytes", 0),
                "fit_seconds": round(sum(fit["seconds"].values()), 3),
                "trials": [t.to_dict() for t in plan.trials], "left_out": plan.left_out}


def _check_output(output: Path) -> None:
    """An output folder must be new, empty, or an earlier scene build."""
    if output.exists() and not output.is_dir():
        raise OutputError(f"{output} is a file; a scene is written into a folder")
    if output.is_dir() and any(p.name != CACHE_DIR for p in output.iterdir()):
        if read_scene_summary(output) is None:
            raise OutputError(f"{output} exists and is not a btfcl scene build; remove it or "
                              "choose another folder")
