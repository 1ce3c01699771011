"""Roofline: every kernel's floating-point operations and compulsory bytes per call, counted
from its source, its time on the device (OpenCL profiling events, kernels alone) and so its
GFLOP/s and GB/s, against this machine's limits measured in the same run: NumPy float32
GEMM for arithmetic, a large copy for memory bandwidth; and what a process pays for the
first write to memory new to it (:func:`first_touch_rates`), which the fits' end-to-end
times include.

Counting rule: an add, multiply, divide or square root is one operation, a multiply-add two;
compares, selects and integer work are none. The compulsory bytes are each input read once
and each output written once; a kernel that re-reads its input from cache moves more.
"""

from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyopencl as cl

from btfcl.compute.device import Device, get_device
from btfcl.compute.gemm import Gemm
from btfcl.compute.lm import LevenbergMarquardt, LmOptions
from btfcl.core.directions import ubo2003
from btfcl.models.fitter import planar_tile
from btfcl.models.laf import LafSolver
from btfcl.models.lobe_fit import (
    LobeKernels,
    light_geometry,
    lobe_solver,
    luminance,
    normalisation,
    starting_lobes,
)
from btfcl.models.lpca import Assigner
from btfcl.models.pca import _Projection
from btfcl.models.rf import RfWork
from btfcl.models.slaf import SlafWork
from btfcl.synth.render import synthesize

# Operations per evaluation, counted in kernels/btfcl_lobes.h and btfcl_math.h: one lobe's
# value is the base (5), btfcl_log2 (16), the power's product (1), btfcl_exp2 (17) and the
# sum (1); its derivatives add 10 (one of them a division).
LOBE_VALUE = 40
LOBE_GRADIENT = 50
LOG_EXP = 16 + 17           # of LOBE_VALUE, the series of btfcl_log2 and btfcl_exp2
SHADE = 81 + 17 + 12        # btfcl_brdf_cos, the visibility's bilinear sample, the rest


def lm_cost_flops(lobes: int, linear: bool = True) -> int:
    """Per sample, kernels/lm.h's cost_at of a lobe model: the model, its residual and, for
    a model with a linear coefficient (LAF's diffuse term, SLAF's view scales; not RF), the
    coefficient's closed-form sums (lm_laf.cl and lm_slaf.cl count alike: SLAF's model adds
    the held diffuse term where LAF subtracts its residual's second part)."""
    return (10 if linear else 5) + LOBE_VALUE * lobes


def lm_normal_flops(lobes: int, linear: bool = True) -> int:
    """Per sample, lm.h's normal_equations of a lobe model: Jacobian, residual, J^T r, the
    packed J^T J (P (P + 1) operations) and, with a linear coefficient, its projection
    sums."""
    p = 4 * lobes
    return ((8 + 4 * p) if linear else (5 + 2 * p)) + LOBE_GRADIENT * lobes + p * (p + 1)


@dataclass
class Row:
    """One kernel call: what it computes, its counted work and its measured seconds."""

    kernel: str
    call: str
    flops: float
    bytes: float
    seconds: float
    note: str = ""


class ProfiledDevice(Device):
    """The default device on a profiling queue, keeping every launch's event by kernel."""

    def __init__(self):
        base = get_device()
        queue = cl.CommandQueue(base.context,
                                properties=cl.command_queue_properties.PROFILING_ENABLE)
        super().__init__(base.cl_device, base.context, queue, base.profile)
        self.events: dict[str, list[cl.Event]] = {}
        self.items: dict[str, int] = {}      # work-items launched, by kernel

    def launch(self, kernel, extent, *args, **options) -> cl.Event:
        event = super().launch(kernel, extent, *args, **options)
        name = kernel.function_name
        self.events.setdefault(name, []).append(event)
        self.items[name] = self.items.get(name, 0) + int(np.prod(extent))
        return event

    def seconds(self, name: str) -> float:
        """Device seconds of every launch of kernel ``name`` since the last :meth:`reset`."""
        self.queue.finish()
        return sum(e.profile.end - e.profile.start for e in self.events.get(name, [])) * 1e-9

    def reset(self) -> None:
        self.queue.finish()
        self.events.clear()
        self.items.clear()


def _best(run, device: ProfiledDevice, names: tuple[str, ...],
          repeats: int) -> dict[str, float]:
    """Per kernel name, the least device seconds of ``repeats`` calls of ``run`` after a
    warm-up call."""
    run()
    best = {name: np.inf for name in names}
    for _ in range(repeats):
        device.reset()
        run()
        for name in names:
            best[name] = min(best[name], device.seconds(name))
    return best


LIMIT_REPEATS = 20     # runs of each limit at least: the best of a few seconds' worth


def machine_limits(repeats: int) -> tuple[float, float]:
    """(GFLOP/s of NumPy's float32 GEMM on 2048² matrices, GB/s of a 512 MiB copy into
    touched memory, read plus write), the best of ``repeats`` (at least LIMIT_REPEATS) runs
    each, so that a moment of interference on a shared machine does not lower a limit."""
    repeats = max(repeats, LIMIT_REPEATS)
    a = np.random.default_rng(0).standard_normal((2048, 2048), dtype=np.float32)
    a @ a
    gemm = min(_wall(lambda: a @ a) for _ in range(repeats))
    source = np.ones(2**27, np.float32)
    target = np.zeros_like(source)
    np.copyto(target, source)
    copy = min(_wall(lambda: np.copyto(target, source)) for _ in range(repeats))
    return 2 * 2048**3 / gemm / 1e9, 2 * source.nbytes / copy / 1e9


# a child process writes once to every 4 KiB page of a new array, twice: the first time the
# pages come from the system's free memory, the second time (a new mapping too) from the
# physical pages the system has just taken back from the first
FIRST_TOUCH = """
import sys, time
import numpy as np
count = int(float(sys.argv[1]) * 2**28)
rates = []
for _ in range(2):
    start = time.perf_counter()
    pages = np.empty(count, np.float32)
    pages[::1024] = 1
    rates.append(count * 4 / 2**30 / (time.perf_counter() - start))
    del pages
print(*rates)
"""


def first_touch_rates(gib: float, idle_seconds: float) -> tuple[float, float]:
    """GiB/s at which a new process first writes ``gib`` GiB it has just allocated, after
    ``idle_seconds`` of this machine's memory lying free (a virtual machine's host may take
    free memory back meanwhile, and back it again page by page), and again right after
    freeing it (pages the system just recycled)."""
    time.sleep(idle_seconds)
    out = subprocess.run([sys.executable, "-c", FIRST_TOUCH, str(gib)], check=True,
                         capture_output=True, text=True).stdout
    fresh, reused = map(float, out.split())
    return fresh, reused


def _wall(run) -> float:
    start = time.perf_counter()
    run()
    return time.perf_counter() - start


def _linear_rows(device: ProfiledDevice, quick: bool, repeats: int) -> list[Row]:
    rng = np.random.default_rng(1)
    gemm = Gemm(device)
    rows = []
    batch, m, k = (2, 81, 8192) if quick else (8, 81, 49152)
    a = gemm.upload(rng.standard_normal((batch, m, k), dtype=np.float32))
    best = _best(lambda: gemm.nt(a), device, ("gemm_nt",), repeats)
    rows.append(Row("gemm_nt", f"{batch} Gram matrices of {m} x {k}",
                    batch * m * (m + 1) * k, 4 * batch * m * k, best["gemm_nt"],
                    "upper triangle (PCA's per-view Gram)"))
    views, lights, texels, components = (4, 81, 1024, 16) if quick else (16, 81, 4096, 16)
    planar = rng.uniform(0, 1, (views, lights, 3, texels)).astype(np.float32)
    basis = np.stack([np.linalg.qr(rng.standard_normal((lights, components)))[0]
                      for _ in range(views)])
    scales = np.ones((views, components + 1), np.float32)       # the 8-bit codes' scales
    project = _Projection(gemm, components, basis, scales)
    best = _best(lambda: project(planar), device, ("pca_project",), repeats)
    # per light: the projection and three models' errors (float, half, 8-bit); per texel
    # the rounding of the mean and Eigen-Textures to half and to 8-bit codes
    per_pair = (lights * (24.75 * components + 39) + 3 + 3 * (3 + 3 * components)
                + 12 * (components + 1))
    rows.append(Row("pca_project", f"{views} views x {texels} texels, {lights} lights, "
                    f"C = {components}", views * texels * per_pair,
                    4 * views * texels * (3 * lights + 3 * (components + 1) + 6),
                    best["pca_project"]))
    clusters, components, dims, texels = (8, 8, 2187, 1024) if quick else (32, 8, 19683, 2048)
    means = rng.standard_normal((clusters, dims)).astype(np.float32)
    bases = np.stack([np.linalg.qr(rng.standard_normal((dims, components)))[0]
                      for _ in range(clusters)]).astype(np.float32)
    assign = Assigner(gemm, means, bases)
    x = gemm.upload(rng.standard_normal((texels, dims), dtype=np.float32))
    names = ("gemm_nt", "row_squares", "lpca_assign")
    best = _best(lambda: assign(x), device, names, repeats)
    width = clusters * (components + 1)
    rows += [Row("gemm_nt", f"LPCA projections: {texels} x {dims} on {width} rows",
                 2 * texels * width * dims, 4 * (texels + width) * dims, best["gemm_nt"]),
             Row("row_squares", f"{texels} rows of {dims}", 2 * texels * dims,
                 4 * texels * dims, best["row_squares"],
                 "its input still in cache from the product before it"),
             Row("lpca_assign", f"{texels} texels, {clusters} clusters x {components}",
                 texels * (clusters * (3 + 3 * components) + components),
                 4 * texels * (width + 2 + components), best["lpca_assign"])]
    return rows


def _lobe_rows(device: ProfiledDevice, quick: bool, repeats: int) -> list[Row]:
    lobes, size = 2, 16
    btf = synthesize("stone", size, ubo2003(), device=device)
    planar = planar_tile(btf.to_array(), device.profile.lm_width)[..., : size * size]
    views, lights, _, n = planar.shape
    rng = np.random.default_rng(2)
    per_view = np.empty((views, 4 * lobes, n), np.float32)
    per_view[:, 0::4] = per_view[:, 1::4] = rng.uniform(-0.5, 0.5, (views, lobes, n))
    per_view[:, 2::4] = rng.uniform(0.3, 1.0, (views, lobes, n))
    per_view[:, 3::4] = rng.uniform(0.5, 40, (views, lobes, n))
    kernels = LobeKernels(device, lobes)
    geometry = light_geometry(btf.lights)
    colours = rng.uniform(0, 0.5, (2, views, 3, n)).astype(np.float32)
    data = kernels.upload(planar)
    best = _best(lambda: (kernels.moments(data, per_view, geometry),
                          kernels.errors(data, per_view, *colours, geometry)),
                 device, ("lobe_moments", "lobe_error"), repeats)
    pairs = views * lights * n
    rows = [Row("lobe_moments", f"{views} x {lights} samples x {n} texels, {lobes} lobes",
                pairs * (LOBE_VALUE * lobes + 24), 4 * (3 * pairs + views * n * (4 * lobes + 9)),
                best["lobe_moments"]),
            Row("lobe_error", f"{views} x {lights} samples x {n} texels, {lobes} lobes",
                pairs * (LOBE_VALUE * lobes + 21),
                4 * (3 * pairs + views * n * (4 * lobes + 8)), best["lobe_error"])]
    fitter = LafSolver(btf.views, btf.lights, lobes, 1, LmOptions(), device)
    y = luminance(planar).reshape(views * lights, -1)
    y = y / normalisation(y, fitter.geometry)
    samples = y.shape[0]
    start = starting_lobes(y, fitter.geometry, lobes, 0)
    held = np.zeros(n, np.float32)
    result = None

    def solve():
        nonlocal result
        result = fitter.solver.solve(y, fitter.geometry, held, start, LmOptions())

    repeats = max(repeats, 5)       # lm_start takes milliseconds
    gathers = ("gather_planes", "gather_blocks")
    best = _best(solve, device, ("lm_start", "lm_iterate", *gathers), repeats)
    # a gather's work-item reads its column's index and one word, and writes the word
    moved = {name: 12 * device.items.get(name, 0) for name in gathers}
    # with a guess of the linear coefficient lm_start makes one cost pass instead of two:
    # the difference times one pass of cost_at, the rest is normal_equations
    guess = np.zeros((n, 1), np.float32)
    one_pass = _best(lambda: fitter.solver.solve(y, fitter.geometry, held, start,
                                                 LmOptions(max_iterations=1), guess),
                     device, ("lm_start",), repeats)["lm_start"]
    cost_pass = best["lm_start"] - one_pass
    cost, normal = lm_cost_flops(lobes), lm_normal_flops(lobes)
    trials = int(result.iterations.sum())
    call = f"LAF {lobes} lobes, {n} problems of {samples} samples"
    rows += [Row("lm_start", call, n * samples * (2 * cost + normal), 4 * n * samples,
                 best["lm_start"], f"two cost passes and the normal equations: "
                 f"{2 * cost + normal} per sample"),
             Row("lm_start: cost_at", f"one pass of the {n} x {samples}", n * samples * cost,
                 4 * n * samples, cost_pass, f"{cost} per sample, {LOG_EXP * lobes} of them in "
                 f"the log2 / exp2 series, {lobes} divisions (the difference of lm_start with "
                 "and without a linear guess)"),
             Row("lm_start: normal_equations", f"one pass of the {n} x {samples}",
                 n * samples * normal, 4 * n * samples, one_pass - cost_pass,
                 f"{normal} per sample, {(4 * lobes) * (4 * lobes + 1)} of them J^T J's "
                 f"multiply-adds, {2 * lobes} divisions"),
             Row("lm_iterate", f"the same, {trials} trial steps in all",
                 trials * samples * (cost + normal), 4 * trials * samples, best["lm_iterate"],
                 f"counted as if every step were kept ({cost + normal} per sample; a rejected "
                 f"one costs {cost}), so an upper bound"),
             Row("gather_planes", "the same solve's compactions: the state of the problems "
                 "still running", 0, moved["gather_planes"], best["gather_planes"],
                 "a copy: its share is of the copy rate"),
             Row("gather_blocks", "the same: their data", 0, moved["gather_blocks"],
                 best["gather_blocks"], "a copy: its share is of the copy rate")]
    rows += _view_model_rows(device, fitter, planar, lobes, repeats)
    return [row for row in rows if row.bytes]      # (a solve that never compacted)


def _view_model_rows(device: ProfiledDevice, fitter: LafSolver, planar: np.ndarray,
                     lobes: int, repeats: int) -> list[Row]:
    """lm_start and lm_iterate of SLAF's and RF's solves of a planar tile (V, L, 3, n), as
    their fits pose them from its LAF fit (``lm_problems``)."""
    views, lights = planar.shape[:2]
    laf = fitter(planar)
    return [*_solve_rows("SLAF", lobe_solver("lm_slaf", lobes, lights, views, device),
                         SlafWork.lm_problems(fitter, planar, laf), lobes, device, repeats),
            *_solve_rows("RF", lobe_solver("lm_rf", lobes, lights, 1, device),
                         RfWork.lm_problems(fitter, planar, laf), lobes, device, repeats)]


def _solve_rows(name: str, solver: LevenbergMarquardt, problems: tuple, lobes: int,
                device: ProfiledDevice, repeats: int) -> list[Row]:
    """lm_start and lm_iterate of ``solver``'s solve of a model's ``problems`` (its
    ``lm_problems``: y, geometry, held, start, options and the linear guess, if any)."""
    y, geometry, held, start, _, *guess = problems
    linear = guess[0] if guess else None
    result = None

    def solve():
        nonlocal result
        result = solver.solve(y, geometry, held, start, LmOptions(), linear)

    best = _best(solve, device, ("lm_start", "lm_iterate"), repeats)
    samples, count = y.shape
    has_linear = solver.groups > 0
    cost, normal = lm_cost_flops(lobes, has_linear), lm_normal_flops(lobes, has_linear)
    passes = (1 if linear is not None else 2) if has_linear else 0
    trials = int(result.iterations.sum())
    return [Row(f"lm_start: {name}", f"{name} {lobes} lobes, {count} problems of {samples} "
                "samples", count * samples * (passes * cost + normal), 4 * count * samples,
                best["lm_start"], f"{passes} cost pass{'es' * (passes != 1)} and the normal "
                f"equations: {passes * cost + normal} per sample"),
            Row(f"lm_iterate: {name}", f"the same, {trials} trial steps in all",
                trials * samples * (cost + normal), 4 * trials * samples, best["lm_iterate"],
                f"counted as if every step were kept ({cost + normal} per sample"
                f"{'' if has_linear else ': no linear coefficient'})")]


def _synthesis_rows(device: ProfiledDevice, quick: bool, repeats: int) -> list[Row]:
    size = 32 if quick else 64
    directions = ubo2003()
    best = _best(lambda: synthesize("stone", size, directions, device=device), device,
                 ("shade",), repeats)
    pairs = len(directions) ** 2 * size * size
    return [Row("shade", f"stone {size}², {len(directions)} x {len(directions)} samples",
                pairs * SHADE, 4 * (3 * pairs + 12 * size * size * len(directions)),
                best["shade"], "trace_views and shadow_map march data-dependent steps: "
                "not counted")]


def section(quick: bool, pages: Path) -> list[str]:
    """Markdown lines of the roofline table."""
    repeats = 2 if quick else 3
    flops_limit, bytes_limit = machine_limits(repeats)
    fresh, reused = first_touch_rates(1.0, idle_seconds=5 if quick else 30)
    device = ProfiledDevice()
    rows = (_linear_rows(device, quick, repeats) + _lobe_rows(device, quick, repeats)
            + _synthesis_rows(device, quick, repeats))
    ridge = flops_limit / bytes_limit
    lines = ["## Roofline: every kernel against this machine's limits", "",
             f"Limits measured in this run: NumPy float32 GEMM (2048²) {flops_limit:.1f} "
             f"GFLOP/s, a 512 MiB copy {bytes_limit:.1f} GB/s (read + write); the ridge point "
             f"is {ridge:.1f} FLOP/byte. Operations counted from each kernel's source (an "
             "add, multiply, divide or square root one, a multiply-add two; compares and "
             "selects none; `benchmarks/roofline.py`), bytes as each input read and each "
             "output written once; seconds from OpenCL profiling events (the kernels alone, "
             f"the best of {repeats} calls), PoCL's CPU device on both cores. *attainable*: "
             "the roofline's bound at the kernel's intensity, min(GEMM, intensity x copy); "
             "*share*: achieved over attainable.", "",
             "Memory new to a process, the first write to each of its pages (a child "
             "process writing one float per 4 KiB page of 1 GiB it has just allocated, "
             f"`first_touch_rates`): {fresh:.2f} GiB/s after {5 if quick else 30} s with "
             f"the memory lying free, {reused:.1f} GiB/s for a second such array allocated "
             "right after the first was freed (physical pages the system just took back). "
             "Where the first is far below the second (a virtual machine whose host takes "
             "free memory back within seconds and backs it again page by page), every GiB "
             "a fit's process allocates beyond the memory it reuses costs "
             f"{1 / fresh:.1f} s of its wall time; no kernel is timed on such memory here "
             "(the buffers are reused from call to call).", "",
             "| kernel | call | GFLOP | MB | FLOP/byte | ms | GFLOP/s | GB/s | bound | "
             "attainable GFLOP/s | share | note |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        intensity = row.flops / row.bytes
        attainable = min(flops_limit, intensity * bytes_limit)
        achieved = row.flops / row.seconds / 1e9
        rate = row.bytes / row.seconds / 1e9
        bound = "arithmetic" if intensity >= ridge else "memory"
        # a copy (no operations) against the copy rate instead
        share = achieved / attainable if row.flops else rate / bytes_limit
        ceiling = f"{attainable:.1f}" if row.flops else "-"
        lines.append(f"| {row.kernel} | {row.call} | {row.flops / 1e9:.3f} | "
                     f"{row.bytes / 1e6:.1f} | {intensity:.1f} | {1e3 * row.seconds:.1f} | "
                     f"{achieved:.1f} | {rate:.2f} | {bound} | "
                     f"{ceiling} | {100 * share:.0f}% | {row.note} |")
    shares = {row.kernel: row.flops / row.seconds / 1e9 / flops_limit for row in rows}
    lines += ["", "What bounds the Levenberg-Marquardt kernel: both of its passes are far above "
              "the ridge point, so memory does not; they reach "
              f"{100 * shares['lm_start: cost_at']:.0f}% (cost, mostly the log2 / exp2 "
              f"series) and {100 * shares['lm_start: normal_equations']:.0f}% (normal "
              "equations: the lobes' derivatives and J^T J's multiply-adds) of NumPy's GEMM "
              "rate, the goal being "
              "50%. GEMM issues nothing but fused multiply-adds on registers; these passes "
              "issue separate multiplies and adds (one operation each), a division per lobe "
              "and sample in each pass and one more per lobe in the Jacobian (a 16-lane "
              "division occupies the divider for many cycles), and compares, selects and integer "
              "instructions that count for nothing, on one dependent chain per sample "
              "(sample loops unrolled by two to overlap two chains). The normal equations' "
              "sums (J^T J's 36 for two lobes, J^T r's and the projection's) outnumber the 32 "
              "vector registers, so some go through memory: each of J^T J's is loaded and "
              "stored once per block of staged Jacobian rows (4 samples on a CPU, "
              "`LaunchProfile.lm_stage`; in `perf record` of the LAF solve, instructions that "
              "address the stack took 21% of normal_equations' samples, against 34% when the "
              "sums were loaded and stored once per sample). The Cholesky step is "
              "per problem, not per sample: it is under 1% of the operations. lm_iterate adds "
              "lanes that idle while others of their vector still run."]
    return [*lines, "", "## The speed goals against what bounds them", "",
            "Each goal of the speed work beside what this page measured, how far it is "
            "where it is not met, and what bounds it (the measurements of the sections "
            "named; the cores busy are a process's CPU seconds over its wall time); `make "
            "bench` fills the table from the page's own tables (`benchmarks/quotes.py`).", "",
            "<!-- quote limits -->(filled from this page's tables)<!-- /quote -->", ""]
