"""Batched Levenberg-Marquardt on OpenCL (``kernels/lm.h``): thousands to millions of
independent small non-linear least-squares problems, one per vector lane.

A model is an OpenCL program (``kernels/lm_laf.cl``, say) that defines the model's value and
analytic Jacobian and includes the solver; the solver is the same for every model and knows
none of them: the program tells it its parameter count and whether it has linear
coefficients (``lm_describe``). Linear coefficients (one per group of consecutive samples)
are projected out, so the iteration searches only the non-linear parameters. Problems that
finish are compacted away between launches, so they stop costing work.
:mod:`btfcl.compute.lm_reference` is the float64 NumPy reference of the same algorithm.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from btfcl.compute.device import Device, get_device
from btfcl.core.errors import ShapeError

RUNNING, CONVERGED, ITERATION_CAP, SINGULAR, NONFINITE, AT_BOUND, STALLED = range(7)
STATUS_NAMES = ("running", "converged", "iteration cap", "singular", "non-finite",
                "at a bound", "stalled")
# the statuses from the best to the worst outcome
SEVERITY = (RUNNING, CONVERGED, ITERATION_CAP, AT_BOUND, STALLED, SINGULAR, NONFINITE)


def worst_status(status: np.ndarray, axis: int) -> np.ndarray:
    """The worst (by SEVERITY) of the statuses along ``axis``."""
    rank = np.argsort(SEVERITY)
    return np.asarray(SEVERITY)[rank[status].max(axis)].astype(status.dtype)


def lm_histograms(status: np.ndarray, iterations: np.ndarray) -> dict:
    """Problems per status name and per count of trial steps."""
    statuses = np.bincount(status, minlength=len(STATUS_NAMES))
    steps, counts = np.unique(iterations, return_counts=True)
    return {"status": {name: int(c) for name, c in zip(STATUS_NAMES, statuses, strict=True)
                       if c},
            "iterations": {int(k): int(c) for k, c in zip(steps, counts, strict=True)}}
COMPACT_BELOW = 0.75       # compact when fewer than this fraction of columns still run


@dataclass(frozen=True)
class LmOptions:
    """Stopping rules: relative cost change ``ftol``, relative scaled step ``xtol`` (the
    step times 1 + lambda: under heavy damping about the scaled gradient step's), scaled
    gradient ``gtol``, and at most ``max_iterations`` trial steps; ``steps_per_launch``
    iterations run between compactions."""

    max_iterations: int = 50
    ftol: float = 1e-6
    xtol: float = 1e-6
    gtol: float = 1e-6
    steps_per_launch: int = 4


@dataclass
class LmResult:
    """Per problem: parameters (N, P), linear coefficients (N, G) (G = 0 without any),
    cost (N,), trial steps taken (N,) and status (N,) (index into STATUS_NAMES)."""

    theta: np.ndarray
    linear: np.ndarray
    cost: np.ndarray
    iterations: np.ndarray
    status: np.ndarray

    def select(self, problems: np.ndarray) -> LmResult:
        """The results of the problems ``problems`` (indices or a mask) only."""
        return LmResult(self.theta[problems], self.linear[problems], self.cost[problems],
                        self.iterations[problems], self.status[problems])

    def replace(self, problems: np.ndarray, other: LmResult) -> None:
        """Overwrite the results of the problems ``problems`` (indices) with ``other``'s."""
        for name in ("theta", "linear", "cost", "iterations", "status"):
            getattr(self, name)[problems] = getattr(other, name)

    def histograms(self) -> dict:
        """Problems per status name and per iteration count."""
        return lm_histograms(self.status, self.iterations)


# per-problem state planes of the solver: name -> planes (a function of P and G)
def _planes(parameters: int, groups: int) -> dict[str, int]:
    return {"theta": parameters, "linear": groups, "trial": groups, "cost": 1, "lambda": 1, "nu": 1,
            "scale": parameters, "jtj": parameters * (parameters + 1) // 2,
            "gradient": parameters}


class LevenbergMarquardt:
    """The solver for one model program, build options and sample grouping on one device.

    Parameters
    ----------
    program : str
        The model's program ``kernels/<program>.cl`` (it includes ``lm.h``).
    defines : mapping
        The model's build options (``LOBES``, say).
    group, groups : int
        Samples per linear coefficient and coefficients per problem (S = group * groups
        samples); a model without linear coefficients ignores the grouping.
    """

    def __init__(self, program: str, defines: Mapping[str, object], group: int, groups: int,
                 device: Device | None = None, vector_width: int | None = None):
        self.device = device or get_device()
        self.vw = vector_width or self.device.profile.lm_width
        self.samples = group * groups
        built = self.device.program(program, {**defines, "VW": self.vw, "GROUP": group,
                                              "GROUPS": groups,
                                              "STAGE": self.device.profile.lm_stage})
        self._start = cl.Kernel(built, "lm_start")
        self._iterate = cl.Kernel(built, "lm_iterate")
        gathers = self.device.program("columns", {"VW": self.vw})
        self._gather_planes = cl.Kernel(gathers, "gather_planes")
        self._gather_blocks = cl.Kernel(gathers, "gather_blocks")
        # the gathers' work-groups, one size for every compaction's width (a vector's
        # columns on a CPU)
        self.gather_group = self.device.profile.scalar_group or self.vw
        self.parameters, linear = self._describe(built)
        self.linear = bool(linear)
        self.groups = groups if self.linear else 0

    def _describe(self, built: cl.Program) -> tuple[int, int]:
        """(parameters, linear) as the program states them."""
        out = np.zeros(2, np.int32)
        buffer = cl.Buffer(self.device.context, cl.mem_flags.WRITE_ONLY, size=out.nbytes)
        cl.Kernel(built, "lm_describe")(self.device.queue, (1,), None, buffer)
        cl.enqueue_copy(self.device.queue, out, buffer)
        return int(out[0]), int(out[1])

    def _check(self, y: np.ndarray, geometry: np.ndarray, held: np.ndarray,
               theta: np.ndarray) -> None:
        s, n = y.shape
        expected = {"y": ((self.samples, n), y.shape), "geometry": ((s, 4), geometry.shape),
                    "held": ((n,), held.shape),
                    "theta": ((n, self.parameters), theta.shape)}
        for name, (want, got) in expected.items():
            if tuple(want) != tuple(got):
                raise ShapeError(f"LM {name} must have shape {want}, got {got}")

    def solve(self, y: np.ndarray, geometry: np.ndarray, held: np.ndarray,
              theta: np.ndarray, options: LmOptions | None = None,
              linear: np.ndarray | None = None) -> LmResult:
        """Fit N problems: data ``y`` (S, N), shared ``geometry`` (S, 4), the per-problem
        input ``held`` (N,), starting parameters ``theta`` (N, P) and optionally a guess of
        the linear coefficients (N, G)."""
        options = options or LmOptions()
        y = np.asarray(y, dtype=np.float32)
        self._check(y, geometry, held, theta)
        n = y.shape[1]
        planes = _planes(self.parameters, max(self.groups, 1))
        state = {name: np.zeros((k, n), np.float32) for name, k in planes.items()}
        state["theta"][:] = np.asarray(theta, np.float32).T
        if linear is not None and self.groups:
            state["linear"][:] = np.asarray(linear, np.float32).T
        state["status"] = np.zeros((1, n), np.int32)
        state["iterations"] = np.zeros((1, n), np.int32)
        result = {name: np.empty_like(state[name]) for name in RESULT}
        data = _Columns.uploaded(self, y, np.asarray(geometry, np.float32),
                                 np.asarray(held, np.float32), state)
        data.start(options, passes=1 if linear is not None else 2)
        while True:
            data.iterate(options)
            running = data.running()
            if not running.any():
                break
            if running.sum() < COMPACT_BELOW * len(data.columns):
                data = data.compacted(running, result)
        data.store(result)
        groups = self.groups
        return LmResult(result["theta"].T.copy(), result["linear"][:groups].T.copy(),
                        result["cost"][0].astype(np.float64), result["iterations"][0],
                        result["status"][0])


STATE = ("theta", "linear", "trial", "cost", "lambda", "nu", "scale", "jtj", "gradient",
         "status", "iterations")     # the kernels' state arguments, in order
RESULT = ("theta", "linear", "cost", "iterations", "status")    # what a solve returns of it


class _Columns:
    """The solver state of a set of problems on the device (``buffers``: one per STATE name,
    ``inputs``: the data, geometry and held inputs), one problem per column, padded to
    ``width``, a multiple of the vector width, with columns that do not run; ``columns``:
    the problem of each column, ``layout``: (planes, dtype) of each state array, 32-bit
    words all. Compacted on the device (``kernels/columns.cl``)."""

    def __init__(self, solver: LevenbergMarquardt, columns: np.ndarray, width: int,
                 buffers: dict[str, cl.Buffer], inputs: dict[str, cl.Buffer],
                 layout: dict[str, tuple[int, np.dtype]]):
        self.solver, self.columns, self.width = solver, columns, width
        self.buffers, self.inputs, self.layout = buffers, inputs, layout
        self.host = {name: np.empty((layout[name][0], width), layout[name][1])
                     for name in RESULT}

    @classmethod
    def uploaded(cls, solver: LevenbergMarquardt, y: np.ndarray, geometry: np.ndarray,
                 held: np.ndarray, state: dict[str, np.ndarray]) -> _Columns:
        """Every problem of ``y`` (S, N) with its ``state`` (name: (planes, N) of float32 or
        int32), copied to the device."""
        n, vw = y.shape[1], solver.vw
        width = max(vw, -(-n // vw) * vw)
        context, mf = solver.device.context, cl.mem_flags

        def upload(array: np.ndarray, flags=mf.READ_WRITE) -> cl.Buffer:
            return cl.Buffer(context, flags | mf.COPY_HOST_PTR,
                             hostbuf=np.ascontiguousarray(array))

        def padded(array: np.ndarray, fill=0) -> np.ndarray:
            out = np.full((array.shape[0], width), fill, array.dtype)
            out[:, :n] = array
            return out

        buffers = {name: upload(padded(array, CONVERGED if name == "status" else 0))
                   for name, array in state.items()}
        blocks = padded(y).reshape(len(y), -1, vw).transpose(1, 0, 2)
        inputs = {"y": upload(blocks, mf.READ_ONLY),
                  "held": upload(padded(held[None]), mf.READ_ONLY),
                  "geometry": upload(geometry, mf.READ_ONLY)}
        return cls(solver, np.arange(n), width, buffers, inputs,
                   {name: (len(array), array.dtype) for name, array in state.items()})

    def _common(self) -> list:
        i = self.inputs
        return [i["y"], i["geometry"], i["held"], np.int32(self.solver.samples),
                np.int32(self.width)]

    def _state(self, names: tuple[str, ...]) -> list:
        return [self.buffers[name] for name in names]

    def start(self, options: LmOptions, passes: int) -> None:
        self.solver.device.launch(self.solver._start, (self.width // self.solver.vw,),
                                  *self._common(), *self._state(STATE), np.int32(passes),
                                  np.float32(options.gtol))

    def iterate(self, options: LmOptions) -> None:
        self.solver.device.launch(self.solver._iterate, (self.width // self.solver.vw,),
                                  *self._common(), *self._state(STATE),
                                  np.int32(options.max_iterations),
                                  np.int32(options.steps_per_launch), np.float32(options.ftol),
                                  np.float32(options.xtol), np.float32(options.gtol))

    def running(self) -> np.ndarray:
        """Which of the columns' problems still run (bool per column)."""
        status = self.host["status"]
        cl.enqueue_copy(self.solver.device.queue, status, self.buffers["status"])
        return status[0, : len(self.columns)] == RUNNING

    def store(self, result: dict[str, np.ndarray]) -> None:
        """Write every column's RESULT planes into ``result`` at its problem's index."""
        n = len(self.columns)
        for name, array in self.host.items():
            cl.enqueue_copy(self.solver.device.queue, array, self.buffers[name])
            result[name][:, self.columns] = array[:, :n]

    def compacted(self, keep: np.ndarray, result: dict[str, np.ndarray]) -> _Columns:
        """The columns in ``keep`` (bool per column) only, gathered on the device, once
        every column's results are in ``result`` (:meth:`store`); the padding repeats a
        column that no longer runs. These columns themselves where the kept ones would
        fill as many vectors."""
        device, vw = self.solver.device, self.solver.vw
        kept = np.flatnonzero(keep)
        width = max(vw, -(-len(kept) // vw) * vw)
        if width == self.width:
            return self
        self.store(result)
        order = np.full(width, np.flatnonzero(~keep)[0], np.int32)
        order[:len(kept)] = kept
        context, mf, solver = device.context, cl.mem_flags, self.solver
        index = cl.Buffer(context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=order)

        def gathered(buffer: cl.Buffer, count: int) -> cl.Buffer:
            out = cl.Buffer(context, mf.READ_WRITE, size=4 * count * width)
            device.launch(solver._gather_planes, (width, count), buffer, out, index,
                          np.int32(self.width), np.int32(width), group=solver.gather_group)
            return out

        buffers = {name: gathered(self.buffers[name], count)
                   for name, (count, _) in self.layout.items()}
        y = cl.Buffer(context, mf.READ_WRITE, size=4 * solver.samples * width)
        device.launch(solver._gather_blocks, (solver.samples * vw, width // vw),
                      self.inputs["y"], y, index, np.int32(solver.samples),
                      group=solver.gather_group)
        inputs = {"y": y, "held": gathered(self.inputs["held"], 1),
                  "geometry": self.inputs["geometry"]}
        return _Columns(solver, self.columns[kept], width, buffers, inputs, self.layout)
