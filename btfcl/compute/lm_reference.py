"""float64 NumPy reference of the batched Levenberg-Marquardt solver (``btfcl.compute.lm``,
``kernels/lm.h``): the same steps, damping and stopping rules, vectorised over problems
instead of vector lanes. Readable documentation, and the tests' yardstick for the OpenCL
solver. A model is any object with the :class:`LmModel` interface; the lobe models' are in
:mod:`btfcl.models.lobe_reference`."""

from __future__ import annotations

from typing import Protocol

import numpy as np
from scipy.linalg import solve_triangular

from btfcl.compute.lm import (
    AT_BOUND,
    CONVERGED,
    ITERATION_CAP,
    NONFINITE,
    RUNNING,
    SINGULAR,
    STALLED,
    LmOptions,
    LmResult,
)

LAMBDA_START, LAMBDA_MIN, LAMBDA_MAX = 1e-3, 1e-9, 1e9
TINY = 1e-30            # lm.h's TINY: below it a pivot or a scale counts as zero


class LmModel(Protocol):
    """f = c_g A + B per sample (as a ``kernels/lm_<model>.cl`` program defines it), for N
    problems of S samples."""

    linear: bool          # with the linear coefficients c_g (else c = 0)

    def parts(self, theta: np.ndarray, c: np.ndarray | None = None):
        """A, B (N, S) at parameters theta (N, P) and, with per-sample coefficients c (N, S),
        G = d(cA + B)/dtheta (N, S, P)."""

    def subset(self, problems: np.ndarray) -> LmModel:
        """The model of the problems ``problems`` only."""

    def valid(self, theta: np.ndarray) -> np.ndarray:
        """Problems (N,) whose parameters a step may reach."""

    def at_bound(self, theta: np.ndarray) -> np.ndarray:
        """Problems (N,) whose parameters lie on the edge of that range."""


def _optimal_coefficients(model: LmModel, theta: np.ndarray, y: np.ndarray,
                          group: int) -> np.ndarray:
    """The coefficients c_g >= 0 (N, G) minimising the cost at theta."""
    a, b, _ = model.parts(theta)
    n = y.shape[0]
    a = a.reshape(n, -1, group)
    r = (y - b).reshape(n, -1, group)
    saa = (a * a).sum(-1)
    c = np.divide((a * r).sum(-1), saa, out=np.zeros_like(saa), where=saa > TINY)
    return np.maximum(c, 0.0)


def _evaluate(model: LmModel, theta: np.ndarray, y: np.ndarray, group: int,
              jacobian: bool):
    """(cost (N,), coefficients (N, G)) and with ``jacobian`` also (J^T J (N, P, P), q (N, P))
    with the variable-projection Jacobian."""
    n = y.shape[0]
    c = _optimal_coefficients(model, theta, y, group) if model.linear \
        else np.zeros((n, y.shape[1] // group))
    per_sample = np.repeat(c, group, axis=1)
    a, b, g = model.parts(theta, per_sample if jacobian else None)
    r = y - per_sample * a - b
    cost = (r * r).sum(1)
    if not jacobian:
        return cost, c
    jtj = np.einsum("nsi,nsj->nij", g, g)
    q = np.einsum("nsi,ns->ni", g, r)
    if model.linear:
        groups = y.shape[1] // group
        ag = (a[:, :, None] * g).reshape(n, groups, group, -1).sum(2)        # (N, G, P)
        aa = (a * a).reshape(n, groups, group).sum(2)
        weight = np.divide(1.0, aa, out=np.zeros_like(aa), where=(aa > TINY) & (c > 0))
        jtj -= np.einsum("ng,ngi,ngj->nij", weight, ag, ag)
    return cost, c, jtj, q


def _damped_step(jtj: np.ndarray, q: np.ndarray, scale: np.ndarray,
                 lam: np.ndarray) -> np.ndarray:
    """Solve (J^T J + lambda D^2) delta = q by Cholesky; the scaled gradient step where the
    damped matrix is not positive definite: as lm.h's damped_step, a pivot (a squared
    diagonal of the factor) must exceed 1e-7 of its column's damped diagonal and TINY."""
    delta = q / np.maximum((1 + lam[:, None]) * scale**2, TINY)
    m = jtj + lam[:, None, None] * np.einsum("ni,ij->nij", scale**2, np.eye(jtj.shape[1]))
    for i in range(len(q)):
        try:
            factor = np.linalg.cholesky(m[i])
        except np.linalg.LinAlgError:
            continue
        pivots = np.diag(factor) ** 2
        if np.all((pivots > 1e-7 * np.diag(m[i])) & (pivots > TINY)):
            z = solve_triangular(factor, q[i], lower=True)
            delta[i] = solve_triangular(factor.T, z, lower=False)
    return delta


def solve(model: LmModel, y: np.ndarray, theta: np.ndarray, group: int,
          options: LmOptions | None = None) -> LmResult:
    """Fit every problem: data y (N, S) (problems along rows here), start theta (N, P)."""
    options = options or LmOptions()
    y = np.asarray(y, np.float64)
    theta = np.array(theta, np.float64)
    n = len(y)
    cost, c, jtj, q = _evaluate(model, theta, y, group, jacobian=True)
    norms = np.sqrt(np.maximum(np.einsum("nii->ni", jtj), 0))
    scale = np.where(norms > 0, norms, 1.0)
    lam = np.full(n, LAMBDA_START)
    nu = np.full(n, 2.0)
    finite = np.isfinite(cost) & np.isfinite(theta).all(1)
    status = np.where(finite, RUNNING, NONFINITE)
    status[finite & _small_gradient(q, scale, cost, options.gtol)] = CONVERGED
    status[finite & _no_information(jtj, cost)] = SINGULAR
    iterations = np.zeros(n, np.int32)
    while (active := status == RUNNING).any():
        idx = np.nonzero(active)[0]
        delta = _damped_step(jtj[idx], q[idx], scale[idx], lam[idx])
        d = scale[idx]
        promised = (q[idx] * delta).sum(1) + lam[idx] * (d**2 * delta**2).sum(1)
        moved = np.sqrt((d**2 * delta**2).sum(1))
        size = np.sqrt((d**2 * theta[idx] ** 2).sum(1))
        candidate = theta[idx] + delta
        with np.errstate(all="ignore"):
            trial_cost, _ = _evaluate(model.subset(idx), candidate, y[idx], group,
                                      jacobian=False)
        valid = model.valid(candidate)
        kept = (trial_cost < cost[idx]) & valid
        reason = np.where(~valid, AT_BOUND, np.where(np.isfinite(trial_cost), CONVERGED,
                                                     STALLED))
        iterations[idx] += 1
        done = kept & ((cost[idx] - trial_cost <= options.ftol * cost[idx])
                       | ((1 + lam[idx]) * moved <= options.xtol * (size + options.xtol)))
        done |= ~kept & (promised <= options.ftol * cost[idx])
        with np.errstate(all="ignore"):      # a rejected step's gain may be huge: unused
            gain = 2 * (cost[idx] - trial_cost) / np.maximum(promised, TINY) - 1
            shrink = np.maximum(1 / 3, 1 - gain**3)
            lam[idx] = np.where(kept, np.maximum(lam[idx] * shrink, LAMBDA_MIN),
                                lam[idx] * nu[idx])
        nu[idx] = np.where(kept, 2.0, nu[idx] * 2)
        keep = idx[kept]
        if len(keep):
            theta[keep] = candidate[kept]
            cost[keep], c[keep], jtj[keep], q[keep] = _evaluate(
                model.subset(keep), theta[keep], y[keep], group, jacobian=True)
            norms = np.sqrt(np.maximum(np.einsum("nii->ni", jtj[keep]), 0))
            scale[keep] = np.maximum(scale[keep], norms)
            done[kept] |= _small_gradient(q[keep], scale[keep], cost[keep], options.gtol)
            status[keep[_no_information(jtj[keep], cost[keep])]] = SINGULAR
        stop = (status[idx] == RUNNING) & (done | (lam[idx] > LAMBDA_MAX))
        outcome = np.where(model.at_bound(theta[idx]), AT_BOUND,
                           np.where(kept, CONVERGED, reason))
        status[idx[stop]] = outcome[stop]
        status[(status == RUNNING) & (iterations >= options.max_iterations)] = ITERATION_CAP
    linear = c if model.linear else np.zeros((n, 0))
    return LmResult(theta, linear, cost, iterations, status)


def _no_information(jtj: np.ndarray, cost: np.ndarray) -> np.ndarray:
    return (np.einsum("nii->ni", jtj) <= 0).all(1) & (cost > 0)


def _small_gradient(q: np.ndarray, scale: np.ndarray, cost: np.ndarray,
                    gtol: float) -> np.ndarray:
    return ((np.abs(q) / scale).max(1) <= gtol * np.sqrt(cost)) | (cost <= 0)
