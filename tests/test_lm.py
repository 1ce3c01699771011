"""The batched Levenberg-Marquardt solver against its float64 reference, on recovery problems
with known parameters and on noisy random data, for each of the three lobe models."""

import numpy as np
import pyopencl as cl
import pytest

from btfcl.compute import lm_reference as ref
from btfcl.compute.device import Device
from btfcl.compute.lm import (
    AT_BOUND,
    CONVERGED,
    ITERATION_CAP,
    NONFINITE,
    SINGULAR,
    LmOptions,
    worst_status,
)
from btfcl.core.errors import ShapeError
from btfcl.models.fitter import planar_tile
from btfcl.models.laf import LafSolver
from btfcl.models.lobe_fit import light_geometry, lobe_solver, pair_geometry
from btfcl.models.lobe_reference import LafLuminance, RfLuminance, SlafLuminance
from btfcl.models.lobes import exponent
from btfcl.models.rf import RfWork
from btfcl.synth.render import synthesize
from tests.conftest import exponent_variable, random_directions

REFERENCES = {"laf": LafLuminance, "slaf": SlafLuminance, "rf": RfLuminance}


def solver(model: str, lobes: int, group: int, groups: int, device: Device):
    """The OpenCL solver of a lobe model's program (kernels/lm_<model>.cl)."""
    return lobe_solver(f"lm_{model}", lobes, group, groups, device)


def random_lobes(rng, count: int, lobes: int, peak: float, sharpest: float) -> np.ndarray:
    """Plausible lobe parameters (count, 4 K): a specular lobe with an exponent up to
    ``sharpest``, then broader ones, with bases up to 0.6-1 times ``peak``, as lobes of
    normalised data have."""
    theta = np.empty((count, 4 * lobes))
    for k in range(lobes):
        size = rng.uniform(0.6, 1.0, count) * peak
        sign = -1.0 if k % 2 == 0 else 1.0
        theta[:, 4 * k] = theta[:, 4 * k + 1] = sign * size * rng.uniform(0.9, 1.1, count)
        theta[:, 4 * k + 2] = size * rng.uniform(0.9, 1.1, count)
        theta[:, 4 * k + 3] = exponent_variable(rng.uniform(2, sharpest, count) / (k + 1))
    return theta


def problem(rng, model: str, count: int, lobes: int, noise: float, sharpest: float = 30):
    """(geometry, data y (S, N), held (N,), true theta, group, groups) of random problems
    whose data follow the model with known parameters plus noise."""
    views, lights = random_directions(rng, 7, "v"), random_directions(rng, 31, "l")
    if model == "rf":
        geometry, group, groups = light_geometry(lights), len(lights), 1
    else:
        geometry = pair_geometry(views, lights)
        group, groups = (len(views) * len(lights), 1) if model == "laf" else (len(lights), 7)
    held = rng.uniform(0.05, 0.3, count)
    # the largest base is |C| for LAF's w = v * l, sqrt(3) |C| for RF's w = l
    theta = random_lobes(rng, count, lobes, 1 / np.sqrt(3) if model == "rf" else 1.0, sharpest)
    evaluator = REFERENCES[model](geometry, held)
    a, b, _ = evaluator.parts(theta)
    coefficients = rng.uniform(0.5, 1.5, (count, groups)) if model == "slaf" else \
        rng.uniform(0.05, 0.3, (count, 1))
    y = np.repeat(coefficients, group, axis=1) * a + b if model != "rf" else b
    y = y + rng.normal(0, noise, y.shape)
    return geometry, y.T.astype(np.float32), held, theta, group, groups


def perturbed(rng, theta: np.ndarray, amount: float) -> np.ndarray:
    start = theta.copy()
    lobes = start.reshape(len(start), -1, 4)
    lobes[:, :, :3] *= rng.uniform(1 - amount, 1 + amount, lobes[:, :, :3].shape)
    lobes[:, :, 3] += rng.normal(0, amount, lobes[:, :, 3].shape)
    return start


@pytest.mark.parametrize("model", ["laf", "slaf", "rf"])
def test_recovers_known_parameters(rng, model, device):
    geometry, y, held, theta, group, groups = problem(rng, model, 48, 1, noise=0.0,
                                                      sharpest=12)
    lm = solver(model, 1, group, groups, device)
    start = perturbed(rng, theta, 0.1)
    result = lm.solve(y, geometry, held.astype(np.float32), start,
                          LmOptions(max_iterations=200))
    data_norm = (y.astype(np.float64) ** 2).sum(0)
    # one lobe from a 10% perturbation: back to the exact fit (float32 residuals) and its
    # parameters (exponents above ~20 lie in flat valleys of the cost at 217 samples and
    # would stop several percent away)
    assert np.all(result.cost <= 1e-8 * data_norm)
    np.testing.assert_allclose(exponent(result.theta[:, 3]), exponent(theta[:, 3]), rtol=1e-2)
    np.testing.assert_allclose(result.theta[:, :3], theta[:, :3], rtol=1e-2, atol=1e-4)
    assert np.all(result.status == CONVERGED)


@pytest.mark.parametrize(("model", "lobes"), [("laf", 1), ("laf", 2), ("slaf", 2), ("rf", 2)])
def test_final_cost_matches_the_float64_reference(rng, model, lobes, device):
    # enough problems that the shares below sit many standard deviations from their bounds
    geometry, y, held, theta, group, groups = problem(rng, model, 256, lobes, noise=0.02)
    start = perturbed(rng, theta, 0.2)
    # tolerances below float32 resolution: both run to their minimum, not to where a
    # tolerance happens to stop them on a flat valley floor
    options = LmOptions(max_iterations=300, ftol=1e-10, xtol=1e-10, gtol=1e-10)
    result = solver(model, lobes, group, groups, device).solve(
        y, geometry, held.astype(np.float32), start, options)
    expected = ref.solve(REFERENCES[model](geometry, held), y.T, start, group, options)
    relative = (result.cost - expected.cost) / expected.cost
    # the same algorithm in float32: costs agree to ~1e-5; now and then float32 rounding
    # sends one problem along another path to another local minimum
    assert np.median(np.abs(relative)) < 1e-4
    assert np.mean(relative <= 1e-3) >= 0.9
    if model != "rf":
        assert result.linear.shape == (256, groups)
        assert np.all(result.linear >= 0)


@pytest.mark.parametrize("model", ["laf", "slaf", "rf"])
def test_states_and_steps_agree_with_the_float64_reference(rng, model, device):
    # 512 problems: over 40 seeds each share below stayed 5 or more standard deviations
    # above its bound (at 64 problems, 1% of seeds fell under one)
    geometry, y, held, theta, group, groups = problem(rng, model, 512, 2, noise=0.02)
    start = perturbed(rng, theta, 0.3)
    options = LmOptions()                       # the fits' own stopping rules
    result = solver(model, 2, group, groups, device).solve(
        y, geometry, held.astype(np.float32), start, options)
    expected = ref.solve(REFERENCES[model](geometry, held), y.T, start, group, options)
    # float32 against float64 on the same path: the same state, steps within two; now and
    # then rounding sends a problem to another local minimum, so the costs agree on most
    assert np.mean(result.status == expected.status) >= 0.9
    assert np.mean(np.abs(result.iterations - expected.iterations) <= 2) >= 0.8
    relative = np.abs(result.cost - expected.cost) / expected.cost
    assert np.median(relative) < 1e-4 and np.mean(relative <= 1e-3) >= 0.85


def test_a_zero_jacobian_is_singular(rng, device):
    geometry, y, held, theta, group, groups = problem(rng, "laf", 8, 1, noise=0.01)
    start = theta.copy()
    start[:, :3] = [0.0, 0.0, -1.0]             # the lobe faces away from every sample
    result = solver("laf", 1, group, groups, device).solve(
        y, geometry, held.astype(np.float32), start)
    expected = ref.solve(REFERENCES["laf"](geometry, held), y.T, start, group)
    assert np.all(result.status == SINGULAR) and np.all(expected.status == SINGULAR)
    assert np.all(result.iterations == 0)


def test_a_fit_held_at_a_bound_says_so(rng, device):
    geometry, _, held, _, group, groups = problem(rng, "laf", 8, 1, noise=0.0)
    # data of a lobe with C_z = 30, beyond C_MAX = 10: the fit ends on the bound
    truth = np.tile([0.0, 0.0, 30.0, exponent_variable(1.0)], (8, 1))
    a, b, _ = REFERENCES["laf"](geometry, held).parts(truth)
    y = (0.1 * a + b).T.astype(np.float32)
    start = truth.copy()
    start[:, 2] = 9.5
    options = LmOptions(max_iterations=200)
    result = solver("laf", 1, group, groups, device).solve(
        y, geometry, held.astype(np.float32), start, options)
    expected = ref.solve(REFERENCES["laf"](geometry, held), y.T, start, group, options)
    assert np.all(result.status == AT_BOUND) and np.all(expected.status == AT_BOUND)
    assert np.all(np.abs(result.theta[:, :3]) <= 10.0)


def test_the_worst_status_follows_severity():
    status = np.array([[CONVERGED, ITERATION_CAP, AT_BOUND, SINGULAR],
                       [CONVERGED, CONVERGED, NONFINITE, ITERATION_CAP]])
    np.testing.assert_array_equal(worst_status(status, axis=0),
                                  [CONVERGED, ITERATION_CAP, NONFINITE, SINGULAR])


def test_compaction_does_not_change_results(rng, device):
    geometry, y, held, theta, group, groups = problem(rng, "laf", 37, 2, noise=0.01)
    lm = solver("laf", 2, group, groups, device)
    start = perturbed(rng, theta, 0.3)
    results = [lm.solve(y, geometry, held.astype(np.float32), start,
                            LmOptions(max_iterations=60, steps_per_launch=steps))
               for steps in (1, 7, 60)]
    for other in results[1:]:       # every plane a solve returns, bit for bit
        for name in ("theta", "linear", "cost", "iterations", "status"):
            np.testing.assert_array_equal(getattr(other, name), getattr(results[0], name))
    assert len(np.unique(results[0].iterations)) > 1      # problems finished at different times


def test_the_gather_kernels_match_numpy(rng, device):
    # kernels/columns.cl: bit-for-bit copies of the kept columns, float bits and status
    # codes alike; the data in blocks of the vector width, (S, columns) -> (columns / VW, S,
    # VW). Work-groups of 64 round both launches up past their ends, where the kernels must
    # write nothing: the targets' tails keep their sentinel.
    vw, planes, samples, width, sentinel = device.profile.lm_width, 5, 7, 48, 0xDEADBEEF
    program = device.program("columns", {"VW": vw})
    mf = cl.mem_flags
    src = rng.integers(0, 2**32, (planes, 64), dtype=np.uint32)
    keep = rng.choice(64, width, replace=False).astype(np.int32)
    blocks = rng.integers(0, 2**32, (64 // vw, samples, vw), dtype=np.uint32)

    def gathered(kernel: str, source: np.ndarray, words: int, extent: tuple[int, int],
                 *sizes: int) -> np.ndarray:
        out = np.full(words + 256, sentinel, np.uint32)
        inputs = [cl.Buffer(device.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a)
                  for a in (source, keep)]
        target = cl.Buffer(device.context, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=out)
        device.launch(cl.Kernel(program, kernel), extent, inputs[0], target, inputs[1],
                      *map(np.int32, sizes), group=64)
        cl.enqueue_copy(device.queue, out, target)
        assert (out[words:] == sentinel).all()
        return out[:words]

    np.testing.assert_array_equal(
        gathered("gather_planes", src, planes * width, (width, planes), 64, width),
        src[:, keep].ravel())
    columns = blocks.transpose(1, 0, 2).reshape(samples, 64)
    expected = columns[:, keep].reshape(samples, width // vw, vw).transpose(1, 0, 2)
    np.testing.assert_array_equal(
        gathered("gather_blocks", blocks, samples * width, (samples * vw, width // vw),
                 samples), expected.ravel())


def test_statuses_and_no_nan_written(rng, device):
    geometry, y, held, theta, group, groups = problem(rng, "laf", 16, 1, noise=0.01)
    start = perturbed(rng, theta, 0.3)
    start[3, 0] = np.nan                                    # a non-finite start
    y[:, 5] = 0.0                                           # nothing to fit, exactly
    start[5, :3] = 0.0
    lm = solver("laf", 1, group, groups, device)
    result = lm.solve(y, geometry, held.astype(np.float32), start,
                          LmOptions(max_iterations=2))
    assert result.status[3] == NONFINITE
    np.testing.assert_array_equal(result.theta[3], start[3].astype(np.float32))
    assert result.status[5] == CONVERGED and result.cost[5] == 0
    finite = np.delete(np.arange(16), 3)
    assert np.isfinite(result.theta[finite]).all() and np.isfinite(result.cost[finite]).all()
    assert (result.status == ITERATION_CAP).any()
    assert result.iterations.max() == 2
    counts = result.histograms()
    assert sum(counts["status"].values()) == 16 and sum(counts["iterations"].values()) == 16


def test_steps_keep_lobes_in_bounds(rng, device):
    geometry, y, held, theta, group, groups = problem(rng, "rf", 64, 2, noise=0.3)
    result = solver("rf", 2, group, groups, device).solve(
        y * 50, geometry, held.astype(np.float32), theta, LmOptions(max_iterations=80))
    lobes = result.theta.reshape(64, 2, 4)
    assert np.abs(lobes[:, :, :3]).max() <= 10.0
    assert np.all((exponent(lobes[:, :, 3]) > 0) & (exponent(lobes[:, :, 3]) <= 1000))


def test_shapes_are_checked(rng, device):
    geometry, y, held, theta, group, groups = problem(rng, "laf", 8, 1, noise=0.0)
    lm = solver("laf", 1, group, groups, device)
    with pytest.raises(ShapeError, match="theta must have shape"):
        lm.solve(y, geometry, held.astype(np.float32), theta[:, :3])
    with pytest.raises(ShapeError, match="y must have shape"):
        lm.solve(y[:-1], geometry, held.astype(np.float32), theta)


@pytest.mark.parametrize(("model", "linear"), [("laf", True), ("slaf", True), ("rf", False)])
def test_the_program_tells_the_solver_its_parameters_and_linearity(model, linear, device):
    lm = solver(model, 3, 81, 2, device)
    assert (lm.parameters, lm.linear) == (12, linear)
    assert lm.groups == (2 if linear else 0)


def test_the_reference_takes_the_gradient_step_where_a_pivot_is_below_tiny():
    # lm.h's damped_step: a pivot must exceed 1e-7 of its damped diagonal and TINY; the
    # second problem's pivot (1e-40 + 1e-3 * 1e-40) passes the first test but not the second
    jtj = np.array([np.diag([1.0, 1.0]), np.diag([1.0, 1e-40])])
    scale = np.array([[1.0, 1.0], [1.0, 1e-20]])
    q = np.array([[2.0, 3.0], [2.0, 3e-40]])
    lam = np.array([1e-3, 1e-3])
    delta = ref._damped_step(jtj, q, scale, lam)
    np.testing.assert_allclose(delta[0], q[0] / (1 + 1e-3), rtol=1e-12)     # Cholesky
    np.testing.assert_allclose(delta[1], q[1] / np.maximum((1 + 1e-3) * scale[1] ** 2,
                                                           ref.TINY), rtol=1e-12)


def test_a_step_that_heavy_damping_shortened_does_not_stop_the_solve(device):
    # RF's problem of view 75 at texel 166 of the 16² synthetic metal, posed as the RF fit
    # poses it from LAF's lobes: a lobe of exponent 436 whose first steps overflow, so a
    # run of rejected steps grows lambda to ~2e3 before one is kept. That step is short
    # because of the damping: counted by the xtol test, it stopped the solve (CONVERGED) at
    # 99.8% of the starting cost, where MINPACK from the same start ends at 0.35%
    btf = synthesize("metal", 16)
    laf_solver = LafSolver(btf.views, btf.lights, 2, 3, LmOptions(), device)
    planar = np.ascontiguousarray(planar_tile(btf.to_array(), 16)[..., :256])
    y, geometry, held, start, options = RfWork.lm_problems(laf_solver, planar,
                                                           laf_solver(planar))
    column = 75 * 256 + 166
    y, held, start = y[:, column:column + 1], held[column:column + 1], start[column:column + 1]
    assert exponent(start[0, 3]) > 400
    model = RfLuminance(geometry, held)
    _, lobe_term, _ = model.parts(start.astype(np.float64))
    start_cost = ((y.T - lobe_term) ** 2).sum()
    result = solver("rf", 2, len(y), 1, device).solve(y, geometry, held, start, options)
    reference = ref.solve(model, y.T, start, len(y), options)
    assert result.cost[0] < 0.1 * start_cost
    assert reference.cost[0] < 0.1 * start_cost
