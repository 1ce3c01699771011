"""The text a person reads after ``btfcl build``: per material what was built, the time of
every step, and what the build skipped."""

from __future__ import annotations

from btfcl.models import get_spec


def _steps(summary: dict, material: str) -> str:
    steps = [s for s in summary["steps"] if s["material"] == material]
    return ", ".join(f"{s['name']} {s['seconds']:.1f} s" + (f" ({s['note']})" if s["note"]
                                                             else "") for s in steps)


def skipped_lines(summary: dict) -> list[str]:
    """What the build did not do, and how much that is."""
    lines = [f"  {name}: not used by the scene, not fitted" for name in summary["unused"]]
    for name, m in summary["materials"].items():
        used, full = m["samples"]
        (h, w), (sh, sw) = m["resolution"], m["source_size"]
        parts = []
        if (h, w) != (sh, sw):
            parts.append(f"filtered {sh}x{sw} -> {h}x{w} before fitting "
                         f"({sh * sw / (h * w):.3g}x fewer texels)")
        for what in ("views", "lights"):
            kept, total = m[what]
            if kept < total:
                parts.append(f"{total - kept} of {total} measured {what} dropped")
        if used < full:
            parts.append(f"the fit sees {used / full:.2%} of the source's values")
        notes = {s["name"]: s["note"] for s in summary["steps"] if s["material"] == name}
        if notes.get("trials") == "cached":
            parts.append("auto's trials reused from the cache")
        elif m["trials"]:
            parts.append(f"auto tried {len(m['trials'])} settings on a texel subset and fitted "
                         "one")
        if m["left_out"]:
            parts.append("left out " + ", ".join(f"{label} ({reason})"
                                                 for label, reason in m["left_out"].items()))
        if notes.get("fit") == "cached":
            parts.append(f"fit reused from the cache (it took {m['fit_seconds']:.1f} s)")
        if parts:
            lines.append(f"  {name}: " + "; ".join(parts))
    return lines


def format_summary(summary: dict) -> str:
    """The build summary as text: a table of materials, step times, skipped work."""
    lines = ["", "| material | model | why | texels | views | lights | eps avg / min / max "
             "| MiB |", "|---|---|---|---|---|---|---|---|"]
    for name, m in summary["materials"].items():
        h, w = m["resolution"]
        lines.append(
            f"| {name} | {get_spec(m['model']).label(m['parameters'])} | {m['reason']} | {h}x{w} | "
            f"{m['views'][0]}/{m['views'][1]} | {m['lights'][0]}/{m['lights'][1]} | "
            f"{m['eps_avg']:.4f} / {m['eps_min']:.4f} / {m['eps_max']:.4f} | "
            f"{m['stored_bytes'] / 2**20:.2f} |")
    lines += ["", "eps: at the resolution the scene uses, over the measured directions its "
              "directions are blended from.",
              "", "steps:"]
    for name in summary["materials"]:
        lines.append(f"  {name}: {_steps(summary, name)}")
    lines += [f"warning: {line}" for line in summary.get("warnings", [])]
    skipped = skipped_lines(summary)
    if skipped:
        lines += ["skipped:", *skipped]
    total = sum(m["stored_bytes"] for m in summary["materials"].values())
    models = ", ".join(sorted({m["model"] for m in summary["materials"].values()}))
    lines.append(f"built in {summary['seconds']:.1f} s; {total / 2**20:.2f} MiB of textures; "
                 f"{summary['library']} for {models}")
    return "\n".join(lines)
