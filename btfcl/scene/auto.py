"""``model = "auto"``: choose a model setting per material from quick trial fits.

Each candidate is fitted to a random subset of the texels the scene uses (at the scene's
resolution and directions). Its eps on that subset estimates the full fit's, and its stored
bytes at the scene's resolution follow exactly from the texture layouts. A material takes the
candidate with the fewest bytes whose eps meets its target, ties going to fewer shader
operations; a memory budget (per material or for the scene's auto materials together) is met
by giving up accuracy where it costs the least.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from btfcl.core.btf import Btf
from btfcl.core.errors import BtfclError
from btfcl.core.precision import texel_bytes
from btfcl.models import get_spec, specs
from btfcl.output.model import TextureSet, direction_texture_names
from btfcl.output.textures import SlotLayout


@dataclass(frozen=True)
class Candidate:
    """A model setting ``auto`` tries, fitted to ``texels`` texels of the material."""

    model: str
    options: dict
    texels: int

    @property
    def label(self) -> str:
        return get_spec(self.model).label(self.options)


def candidates() -> list[Candidate]:
    """Every model's trial settings (its spec's ``trials``), in registry order: from the
    cheapest to render to the most expensive family. Lobe models fit texels independently,
    so a few hundred texels estimate their mean error well; PCA and LPCA share bases over
    texels and get more, to avoid over-fitting."""
    return [Candidate(name, dict(options), spec.trial_texels)
            for name, spec in specs().items() for options in spec.trials]


def texel_sample(btf: Btf, count: int, seed: int = 0) -> Btf:
    """A BTF of up to ``count`` texels of ``btf`` chosen at random (all when it has fewer),
    laid out as a near-square mosaic padded by repeating texels."""
    total = btf.height * btf.width
    if count >= total:
        return btf.load()
    chosen = np.sort(np.random.default_rng(seed).choice(total, count, replace=False))
    rows, cols = np.divmod(chosen, btf.width)
    side = math.isqrt(count)
    width = side if side * side == count else side + 1
    height = math.ceil(count / width)
    picked = np.empty((*btf.shape[:2], count, 3), dtype=np.float32)
    for tile in btf.tiles():
        inside = ((rows >= tile.rows.start) & (rows < tile.rows.stop)
                  & (cols >= tile.cols.start) & (cols < tile.cols.stop))
        picked[:, :, inside] = tile.data[:, :, rows[inside] - tile.row0,
                                         cols[inside] - tile.col0]
    padded = np.resize(np.moveaxis(picked, 2, 0), (height * width, *picked.shape[:2], 3))
    mosaic = np.moveaxis(padded.reshape(height, width, *picked.shape[:2], 3), (0, 1), (2, 3))
    return Btf.from_array(mosaic, btf.views, btf.lights)


def bytes_at(textures: dict[str, TextureSet], height: int, width: int) -> int:
    """Bytes the textures of a trial would take for a material of height x width texels:
    per-texel images are laid out again at that size, tables are as they are."""
    lookups = {direction_texture_names(name)[0] for name in ("views", "lights")}
    total = 0
    for name, texture in textures.items():
        layout = texture.layout
        if isinstance(layout, SlotLayout) and name not in lookups:
            planned = SlotLayout.plan(layout.count, height, width, layout.channels)
            total += sum(math.prod(planned.array_shape(a)[:-1]) for a in range(planned.arrays)) \
                * texel_bytes(texture.precision, layout.channels)
        else:
            total += texture.nbytes
    return total


@dataclass
class Trial:
    """One candidate's trial: its eps on the subset, bytes and shader operations at the
    scene's size."""

    model: str
    options: dict
    eps_avg: float
    stored_bytes: int
    operations: int          # TEX + ALU per fragment and light; 0 when not counted

    @property
    def label(self) -> str:
        return get_spec(self.model).label(self.options)

    def to_dict(self) -> dict:
        return {"model": self.model, "options": self.options, "eps_avg": self.eps_avg,
                "stored_bytes": self.stored_bytes, "operations": self.operations}


def _order(trial: Trial) -> tuple:
    return (trial.stored_bytes, trial.operations, trial.eps_avg)


def choose(trials: list[Trial], eps_target: float | None,
           budget_bytes: float | None) -> tuple[Trial, str]:
    """The trial a material takes and why: the fewest bytes meeting ``eps_target`` within
    ``budget_bytes``; without a target, the lowest eps within the budget."""
    if not trials:
        raise BtfclError("no auto candidate could be fitted to this material's data")
    affordable = [t for t in trials if budget_bytes is None or t.stored_bytes <= budget_bytes]
    if not affordable:
        cheapest = min(trials, key=_order)
        raise BtfclError(f"no candidate fits the budget of {budget_bytes / 2**20:.3g} MiB; the "
                         f"smallest, {cheapest.label}, needs "
                         f"{cheapest.stored_bytes / 2**20:.3g} MiB")
    budget = "" if budget_bytes is None else f" within {budget_bytes / 2**20:.3g} MiB"
    if eps_target is not None:
        meeting = [t for t in affordable if t.eps_avg <= eps_target]
        if meeting:
            best = min(meeting, key=_order)
            return best, (f"fewest bytes with trial eps {best.eps_avg:.4f} <= target "
                          f"{eps_target:g}{budget}")
        best = min(affordable, key=lambda t: (t.eps_avg, *_order(t)))
        return best, (f"no candidate{budget} reaches eps {eps_target:g}; lowest trial eps "
                      f"{best.eps_avg:.4f}")
    best = min(affordable, key=lambda t: (t.eps_avg, *_order(t)))
    return best, f"lowest trial eps {best.eps_avg:.4f}{budget}"


def share_budget(choices: dict[str, Trial], trials: dict[str, list[Trial]],
                 budget_bytes: float) -> dict[str, Trial]:
    """Meet a budget for several materials together: while the total is over it, move one
    material to a smaller candidate, the move that raises eps the least per byte saved."""
    chosen = dict(choices)
    while sum(t.stored_bytes for t in chosen.values()) > budget_bytes:
        best = None
        for name, current in chosen.items():
            for smaller in trials[name]:
                saved = current.stored_bytes - smaller.stored_bytes
                if saved <= 0:
                    continue
                cost = max(smaller.eps_avg - current.eps_avg, 0.0) / saved
                if best is None or cost < best[0]:
                    best = (cost, name, smaller)
        if best is None:
            total = sum(min(t.stored_bytes for t in ts) for ts in trials.values())
            raise BtfclError(f"the auto materials need at least {total / 2**20:.3g} MiB, over "
                             f"the scene's budget of {budget_bytes / 2**20:.3g} MiB")
        chosen[best[1]] = best[2]
    return chosen


def run_trials(btf: Btf, height: int, width: int, fit: Callable[..., tuple[dict, dict]],
               count_operations: Callable[[dict], int],
               seed: int = 0) -> tuple[list[Trial], dict[str, str]]:
    """Fit every candidate to a texel subset of ``btf``; ``fit(sample, model, options)``
    returns the fit's (manifest, textures), ``count_operations(manifest)`` its shader cost.
    Candidates the data cannot take (more PCA components than lights, say) are left out;
    returns the trials and, per left-out candidate's label, why."""
    samples: dict[int, Btf] = {}
    trials, left_out = [], {}
    for candidate in candidates():
        if candidate.texels not in samples:
            samples[candidate.texels] = texel_sample(btf, candidate.texels, seed)
        try:
            manifest, textures = fit(samples[candidate.texels], candidate.model,
                                     candidate.options)
        except BtfclError as error:
            left_out[candidate.label] = str(error)
            continue
        trials.append(Trial(candidate.model, dict(candidate.options),
                            float(manifest["fit"]["eps_avg"]), bytes_at(textures, height, width),
                            count_operations(manifest)))
    return trials, left_out
