"""The figures other pages quote from ``docs/benchmarks.md``, derived from its tables: each
quote is a sentence between ``<!-- quote NAME -->`` and ``<!-- /quote -->`` in
``docs/models.md`` or ``docs/stability.md``, rewritten from the page by ``make bench`` (and
by ``python -m benchmarks.quotes`` on its own), so prose never restates a number by hand.
A table a quote needs and the page lacks leaves that quote as it was, with a warning."""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Callable
from pathlib import Path

from benchmarks.lobe_search import WITHIN

Table = list[dict[str, str]]
QUOTE = re.compile(r"<!-- quote (?P<name>[\w-]+) -->.*?<!-- /quote -->", re.DOTALL)


def _distinct(header: list[str]) -> list[str]:
    """Column names with repeats numbered: "speed-up", "speed-up 2"."""
    seen: dict[str, int] = {}
    names = []
    for name in header:
        seen[name] = seen.get(name, 0) + 1
        names.append(name if seen[name] == 1 else f"{name} {seen[name]}")
    return names


def tables(page: str) -> dict[str, Table]:
    """The first table after each ``## heading`` of a markdown page, as rows of column ->
    cell, by heading (a repeated column name gets its count: "speed-up 2")."""
    found: dict[str, Table] = {}
    for part in re.split(r"^## ", page, flags=re.MULTILINE)[1:]:
        heading, _, body = part.partition("\n")
        rows = [line for line in body.splitlines() if line.startswith("|")]
        if len(rows) < 3:
            continue
        cells = [[c.strip() for c in row.strip("|").split("|")] for row in rows]
        header = _distinct(cells[0])
        found[heading.strip()] = [dict(zip(header, row, strict=False)) for row in cells[2:]
                                  if not row[0].startswith("↳")]
    return found


def table(found: dict[str, Table], heading: str) -> Table:
    """The table under the heading that starts with ``heading``; KeyError when none does."""
    for name, rows in found.items():
        if name.startswith(heading):
            return rows
    raise KeyError(heading)


def row(rows: Table, column: str, value: str) -> dict[str, str]:
    return next(r for r in rows if r[column] == value)


def number(cell: str) -> float:
    """The leading number of a cell ("1.58", "81.2%", "0.1086 / ...")."""
    return float(re.match(r"[-+0-9.e]+", cell.strip()).group(0))


def _fits(found: dict[str, Table]) -> str:
    lobes = table(found, "LAF, SLAF and RF at the paper's settings")
    linear = table(found, "PCA and LPCA at the paper's settings")
    laf, slaf, rf = (row(lobes, "model", m) for m in ("LAF", "SLAF", "RF"))
    pca, lpca = row(linear, "model", "PCA 16"), row(linear, "model", "LPCA 32 x 8")
    return (f"LAF (2 lobes, 3 starts) fits in {number(laf['fit s']):.0f} s, SLAF in "
            f"{number(slaf['fit s']):.0f} s and RF in {number(rf['fit s']):.0f} s (each "
            "including the LAF fit it starts from; the paper, on 2003 hardware: \"several "
            f"hours\"), peaking at {number(laf['peak GiB']):.1f}, "
            f"{number(slaf['peak GiB']):.1f} and {number(rf['peak GiB']):.1f} GiB of memory; "
            f"PCA 16 in {number(pca['fit s']):.0f} s and LPCA 32 x 8 in "
            f"{number(lpca['fit s']):.0f} s (\"a few minutes\" and \"one to two hours\").")


def _optimum(found: dict[str, Table]) -> str:
    pca = table(found, "PCA against the optimum")
    lpca = table(found, "LPCA against a float64 Lloyd")
    worst = max(number(r["ratio"]) for r in pca)
    lloyd = [number(r["btfcl / Lloyd"]) for r in lpca]
    return (f"PCA's eps is within {100 * (worst - 1):.1f}% of the float64 SVD optimum on all "
            f"{len(pca)} synthetic materials; LPCA's training error over that of an "
            f"independent float64 implementation from the same seeds (exact PCA per cluster "
            f"in every update) is {min(lloyd):.4f} to {max(lloyd):.4f}.")


def _growth(found: dict[str, Table]) -> str:
    growth = table(found, "Growth with the data")        # one run: its rows compare

    def fit(sampling: str, texels: str, model: str) -> dict[str, str]:
        return next(r for r in growth if (r["sampling"], r["texels"], r["model"])
                    == (sampling, texels, model))

    def ratio(model: str, larger: tuple[str, str], smaller: tuple[str, str]) -> float:
        return number(fit(*larger, model)["fit s"]) / number(fit(*smaller, model)["fit s"])

    grown = {m: ratio(m, ("ubo2003", "128²"), ("ubo2003", "64²")) for m in ("LAF", "PCA")}
    wide = {m: ratio(m, ("ubo2014", "64²"), ("ubo2003", "64²")) for m in ("LAF", "PCA")}
    peaks = [number(fit("ubo2003", size, "LAF")["peak GiB"]) for size in ("32²", "128²")]
    return (f"from 64² to 128² texels LAF takes {grown['LAF']:.1f} times as long and PCA "
            f"{grown['PCA']:.1f} times, for 4 times the texels. Peak memory is bounded by the "
            f"tile size, not the material (LAF: {peaks[0]:.1f} GiB at 32², {peaks[1]:.1f} GiB "
            "at 128²). UBO2014's 151 x 151 directions (3.5 times UBO2003's samples) make a 64² "
            f"LAF fit {wide['LAF']:.1f} times and a PCA fit {wide['PCA']:.1f} times as long.")


def _scipy(found: dict[str, Table]) -> str:
    rows = table(found, "Levenberg-Marquardt against scipy")
    share = next(c for c in rows[0] if c.startswith("within"))

    def of(solver: str, column: str) -> list[float]:
        return [number(r[column]) for r in rows if r["solver"].startswith(solver)]

    def span(values: list[float], unit: str = "") -> str:
        return f"{min(values):.0f}{unit} to {max(values):.0f}{unit}"

    best = next(r["solver"] for r in rows if r["solver"].startswith("btfcl --starts"))
    return (f"per core, btfcl's default fit is {span(of('btfcl default', 'speed-up over scipy'))} "
            "times faster per texel than scipy with the analytic Jacobian, and with scipy's "
            "starts each run to convergence under scipy's stopping rule "
            f"{span(of('btfcl 3 starts', 'speed-up over scipy'))} times. Against the lowest "
            "cost known for each texel (within 1e-3, relative), btfcl's default ends there on "
            f"{span(of('btfcl default', share), '%')} of the texels depending on the material, "
            f"`{best.removeprefix('btfcl ')}` on {span(of(best, share), '%')} and scipy on "
            f"{span(of('scipy', share), '%')}; the mean eps of btfcl's default is within "
            f"{math.ceil(100 * _eps_gap(rows)) / 100:.2f}% of scipy's on every material.")


def _scipy_views(found: dict[str, Table]) -> str:
    rows = table(found, "SLAF and RF against scipy")
    share = next(c for c in rows[0] if c.startswith("within"))

    def of(model: str, solver: str, column: str) -> list[float]:
        return [number(r[column]) for r in rows
                if r["model"] == model and r["solver"].startswith(solver)]

    def span(values: list[float], form: str = ".0f", unit: str = "") -> str:
        low, high = f"{min(values):{form}}{unit}", f"{max(values):{form}}{unit}"
        return low if low == high else f"{low} to {high}"

    parts = []
    for model in ("SLAF", "RF"):
        fit = "btfcl, scipy's rule"
        parts.append(f"{model}'s solve is {span(of(model, fit, 'speed-up over scipy'))} "
                     "times faster per texel and core than scipy under scipy's stopping "
                     f"rule, its summed cost {span(of(model, fit, 'cost x scipy'), '.3f')} "
                     f"times scipy's; its problems end within {WITHIN:g} of the lower cost on "
                     f"{span(of(model, fit, share), '.0f', '%')}, scipy's on "
                     f"{span(of(model, 'scipy', share), '.0f', '%')}")
    return "; ".join(parts) + "."


def _eps_gap(rows: Table) -> float:
    """The largest relative difference, in percent, between btfcl's default eps and scipy's
    on a material of the scipy table."""
    def eps(material: str, solver: str) -> float:
        return number(next(r["eps"] for r in rows
                           if r["material"] == material and r["solver"].startswith(solver)))

    return max(100 * abs(eps(m, "btfcl default") / eps(m, "scipy") - 1)
               for m in {r["material"] for r in rows})


def _scales(found: dict[str, Table]) -> str:
    rows = table(found, "Values over ten decades")
    pca = [number(r["PCA / float64 SVD"]) for r in rows]
    laf = max(abs(number(r["LAF / unscaled"]) - 1) for r in rows)
    scales = [number(r["scale"]) for r in rows]
    return (f"stone 32² texels multiplied by {min(scales):g} to {max(scales):g}): PCA's eps "
            f"divided by the scale is {min(pca):.4f} to {max(pca):.4f} times the float64 SVD's "
            f"at every scale; LAF's eps divided by the scale stays within {100 * laf:.2f}% of "
            "the unscaled fit.")


def _lobe_rounding(found: dict[str, Table]) -> str:
    rows = table(found, "float32 lobe evaluation against float64")
    medians = ", ".join(f"{r['median relative error']} at n = {r['exponent n']}"
                        for r in rows)
    largest = max(rows, key=lambda r: number(r["largest"]))
    return (f"the median relative error of the kernel's lobe sums is {medians} (largest "
            f"{largest['largest']}, at n = {largest['exponent n']}), following n 2^-24.")


GOAL_SIZE = 256      # texels a side of the material the fit and eval goals are set for


def _size(found: dict[str, Table], heading: str) -> int:
    """Texels a side of the material of the section whose heading starts with ``heading``
    (its "(256² texels" part)."""
    name = next(name for name in found if name.startswith(heading))
    return int(re.search(r"\((\d+)²", name).group(1))


def _over(measured: float, goal: float, size: int = GOAL_SIZE, rate: bool = False) -> str:
    """How far a time (at most ``goal``) or a ``rate`` (at least ``goal``) is from its goal:
    "met", or the speed-up it still needs; one measured on a material of another size is
    not compared."""
    if size != GOAL_SIZE:
        return f"(the goal is set at {GOAL_SIZE}²)"
    slower = goal / measured if rate else measured / goal
    return "met" if slower <= 1 else f"{slower:.2f}x too slow"


def _busy(cpu: float, wall: float, cores: int = 2) -> str:
    return f"{cpu / wall:.1f} of {cores} cores busy"


def _factor(times: float) -> str:
    """A factor of at least 1, to one decimal, or two where one would show 1.0."""
    return f"{times:.2f}" if times < 1.05 else f"{times:.1f}"


def _times_too_slow(rates: list[float], goal: float) -> str:
    """"met", or how many times too slow the fastest and the slowest of ``rates`` (speed-ups,
    shares of a limit) are against ``goal`` (where some meet it, how many, and the slowest)."""
    if min(rates) >= goal:
        return "met"
    if max(rates) >= goal:
        met = sum(r >= goal for r in rates)
        return f"met on {met} of {len(rates)}; the slowest {_factor(goal / min(rates))}x too slow"
    return f"{_factor(goal / max(rates))}-{_factor(goal / min(rates))}x too slow"


def _limits(found: dict[str, Table]) -> str:
    """The speed goals (the store, eval, each fit's wall time, the LM kernel's rate, the
    speed-up over scipy) against this page's measurements, and what bounds each."""
    storage = table(found, "Evaluation and storage")
    reading = table(found, "Reading a chunked store")
    linear = table(found, "PCA and LPCA at the paper's settings")
    lobes = table(found, "LAF, SLAF and RF at the paper's settings")
    evaluated = row(table(found, "Evaluating the fits"), "fit", "PCA 16")
    roofline = table(found, "Roofline")
    scipy = table(found, "Levenberg-Marquardt against scipy")
    views = table(found, "SLAF and RF against scipy")
    read = number(next(r for r in storage if r["step"].startswith("read all tiles"))
                  ["GiB/s of float32 data"])
    files, copy, uncompressed = (
        number(next(r for r in reading if r["codec"].startswith(start))["read GiB/s"])
        for start in ("limit: the default's chunk files", "limit: a tile", "uncompressed"))
    shares: dict[str, list[float]] = {"LAF": [], "SLAF": [], "RF": []}
    for r in roofline:
        if r["kernel"].startswith("lm_"):       # "lm_iterate: SLAF", or LAF's without a name
            model = r["kernel"].partition(": ")[2]
            shares[model if model in shares else "LAF"].append(number(r["share"]))

    def span(model: str) -> str:
        return f"{min(shares[model]):.0f}-{max(shares[model]):.0f}%"

    lm, lm_span = shares["LAF"], span("LAF")

    def laf_speedups(solver: str) -> list[float]:
        return [number(r["speed-up over scipy"]) for r in scipy if r["solver"] == solver]

    equal, default = laf_speedups("btfcl 3 starts to convergence"), laf_speedups("btfcl default")

    def ceiling(ups: list[float], model: str) -> str:
        """The most the speed-ups could reach with every LM kernel of ``model`` at the GEMM
        rate: the time of its kernels, each at a share s >= the lowest, and of the rest
        shrinks at most by the lowest share."""
        lowest = min(shares[model]) / 100
        return (f"at the GEMM rate they would reach at most {min(ups) / lowest:.0f}-"
                f"{max(ups) / lowest:.0f}x (each speed-up over the kernels' lowest share)")

    store_size = _size(found, "Evaluation and storage")
    rows = [
        ("store read, at least 1.5 GiB/s", f"{read:.2f} GiB/s at {store_size}²",
         _over(read, 1.5, store_size, rate=True),
         f"reading more than decoding: an uncompressed store reads at {uncompressed:.1f} "
         f"GiB/s, the chunk files' bytes at {files:.1f} GiB/s, a tile is copied at "
         f"{copy:.1f} GiB/s (\"Reading a chunked store\")")]
    linear_size = _size(found, "PCA and LPCA at the paper's settings")
    lobe_size = _size(found, "LAF, SLAF and RF at the paper's settings")
    eval_s, eval_goal = number(evaluated["eval s"]), number(evaluated["goal s"])
    eval_rate = number(evaluated["GiB/s"])
    rows.append((f"`btfcl eval` of the PCA fit, under {eval_goal:g} s and 1 GiB/s",
                 f"{eval_s:.1f} s, {eval_rate:.2f} GiB/s at {linear_size}²",
                 _over(max(eval_s / eval_goal, 1 / eval_rate), 1, linear_size),  # both
                 f"the cores ({_busy(number(evaluated['CPU s']), eval_s)}): the "
                 "reference decoder, the reading and the comparison share them"))
    for model in ("PCA 16", "LPCA 32 x 8"):
        fit = row(linear, "model", model)
        seconds, goal = number(fit["fit s"]), number(fit["goal s"])
        rows.append((f"{model} fit, under {goal:g} s", f"{seconds:.1f} s at {linear_size}²",
                     _over(seconds, goal, linear_size),
                     f"{_busy(number(fit['CPU s']), seconds)}; its phases are in \"PCA and "
                     "LPCA at the paper's settings\""))
    for model in ("LAF", "SLAF", "RF"):
        fit = row(lobes, "model", model)
        seconds, goal = number(fit["fit s"]), number(fit["goal s"])
        rows.append((f"{model} fit, under {goal:g} s", f"{seconds:.1f} s at {lobe_size}²",
                     _over(seconds, goal, lobe_size),
                     f"{_busy(number(fit['CPU s']), seconds)}; the LM kernels run at "
                     f"{lm_span} of the GEMM rate (roofline)"))
    peak = max(number(r["peak GiB"]) for r in [*linear, *lobes])
    rows.append(("peak memory of every fit, under 6 GB", f"{peak:.2f} GiB",
                 "met" if peak * 2**30 <= 6e9 else "over", ""))
    rows.append(("LM kernel, 50% of the GEMM rate", lm_span,
                 _times_too_slow(lm, 50),
                 "the instruction mix and the registers, not memory bandwidth (both passes far "
                 "above the ridge point): separate multiplies and adds, a division per lobe "
                 "and sample, the log2 / exp2 series, sums that outnumber the vector registers "
                 "(the roofline's note)"))
    rows.append(("LAF 100x scipy's throughput per core (scipy's 3 starts, its stopping "
                 "rule)", f"{min(equal):.0f}-{max(equal):.0f}x", _times_too_slow(equal, 100),
                 f"the arithmetic limit: the LM kernels run at {lm_span} of the GEMM rate; "
                 f"{ceiling(equal, 'LAF')}. The default fit, with its own search and accuracy: "
                 f"{min(default):.0f}-{max(default):.0f}x"))
    for model in ("SLAF", "RF"):
        ups = [number(r["speed-up over scipy"]) for r in views
               if r["model"] == model and r["solver"] == "btfcl, scipy's rule"]
        shape = ("scipy's overhead per iteration is spread over the V L samples of a "
                 "texel's one problem" if model == "SLAF" else
                 "scipy's overhead per iteration weighs on each of a texel's V problems of "
                 "L samples")
        rows.append((f"{model} 100x scipy's throughput per core (its LM solve, scipy's "
                     "stopping rule)",
                     f"{min(ups):.0f}-{max(ups):.0f}x", _times_too_slow(ups, 100),
                     f"the LM kernels' rate ({span(model)} of GEMM; {ceiling(ups, model)}); "
                     f"{shape}"))
    lines = ["", "| goal | measured | met, or how far | what bounds it |", "|---|---|---|---|",
             *(f"| {goal} | {value} | {far} | {bound} |" for goal, value, far, bound in rows),
             ""]
    return "\n".join(lines)


QUOTES: dict[str, Callable[[dict[str, Table]], str]] = {
    "fits": _fits, "optimum": _optimum, "growth": _growth, "scipy": _scipy,
    "scipy-views": _scipy_views,
    "scales": _scales, "lobe-rounding": _lobe_rounding, "limits": _limits}
PAGES = ("models.md", "stability.md")     # and the benchmark page itself (its goals table)


def refresh(docs: Path, page: str = "benchmarks.md") -> list[str]:
    """Rewrite the quotes of the pages in ``docs`` and of ``docs/page`` itself from
    ``docs/page``; returns warnings for quotes whose tables the page lacks."""
    found = tables((docs / page).read_text())
    warnings = []

    def quoted(match: re.Match) -> str:
        name = match.group("name")
        try:
            text = QUOTES[name](found)
        except (KeyError, StopIteration, ValueError, AttributeError) as error:
            warnings.append(f"quote {name}: {page} lacks what it needs ({error!r}); kept")
            return match.group(0)
        return f"<!-- quote {name} -->{text}<!-- /quote -->"

    for name in dict.fromkeys((*PAGES, page)):
        path = docs / name
        path.write_text(QUOTE.sub(quoted, path.read_text()))
    return warnings


if __name__ == "__main__":
    for line in refresh(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("docs")):
        print(line, file=sys.stderr)
