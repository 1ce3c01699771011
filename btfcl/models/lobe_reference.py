"""float64 NumPy references of the lobe models' Levenberg-Marquardt programs
(``kernels/lm_laf.cl``, ``lm_slaf.cl``, ``lm_rf.cl`` over ``btfcl_lobes.h``), in the
interface of :func:`btfcl.compute.lm_reference.solve`. Each is f = c_g A + B per sample on
luminance, with ``geometry`` (S, 4) holding the lobe weights w and lz and ``held`` (N,) the
per-problem input (the diffuse luminance SLAF and RF hold)."""

from __future__ import annotations

import numpy as np

from btfcl.models.lobes import C_MAX, EXPONENT_MAX, exponent, lafortune


def lobes(theta: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sum of the lobes (N, S) of parameters theta (N, 4K) over sample weights w (S, 3), and
    its derivatives (N, S, 4K) by theta (kernels/btfcl_lobes.h)."""
    n_problems, count = theta.shape[0], theta.shape[1] // 4
    total = np.zeros((n_problems, len(w)))
    grad = np.zeros((n_problems, len(w), 4 * count))
    for k in range(count):
        c, u = theta[:, 4 * k:4 * k + 3], theta[:, 4 * k + 3]
        n = exponent(u)[:, None]
        base = c @ w.T                                          # (N, S)
        positive = base > 0
        clamped = np.where(positive, base, 1.0)
        lobe = lafortune(base, n)
        total += lobe
        along = np.where(positive, n * lobe / clamped, 0.0)
        grad[:, :, 4 * k:4 * k + 3] = along[:, :, None] * w[None]
        slope = n * (1 - n / EXPONENT_MAX)
        grad[:, :, 4 * k + 3] = np.where(positive, lobe * np.log(clamped), 0.0) * slope
    return total, grad


class LobeLuminance:
    """What the three lobe programs share: the samples' geometry, the held input, and the
    parameter bound |C_j| <= C_MAX (``lobes_valid``)."""

    linear = True

    def __init__(self, geometry: np.ndarray, held: np.ndarray):
        self.w = np.asarray(geometry[:, :3], np.float64)
        self.lz = np.asarray(geometry[:, 3], np.float64)
        self.held = np.asarray(held, np.float64)[:, None]

    def subset(self, problems: np.ndarray) -> LobeLuminance:
        other = type(self).__new__(type(self))
        other.w, other.lz, other.held = self.w, self.lz, self.held[problems]
        return other

    def valid(self, theta: np.ndarray) -> np.ndarray:
        c = np.abs(theta.reshape(len(theta), -1, 4)[:, :, :3])
        return (c <= C_MAX).all(axis=(1, 2))

    def at_bound(self, theta: np.ndarray) -> np.ndarray:
        """``lobes_at_bound``: a |C_j| within 1e-4 of C_MAX, or an exponent within 0.1% of
        EXPONENT_MAX."""
        lobes = theta.reshape(len(theta), -1, 4)
        near_c = (np.abs(lobes[:, :, :3]) >= C_MAX * (1 - 1e-4)).any(axis=(1, 2))
        return near_c | (lobes[:, :, 3] >= np.log(999.0)).any(axis=1)


class LafLuminance(LobeLuminance):
    """``lm_laf.cl``: Y ~ lz (c + sum_k s_k), the diffuse luminance c the linear coefficient."""

    def parts(self, theta: np.ndarray, c: np.ndarray | None = None):
        s, ds = lobes(theta, self.w)
        lz = self.lz[None]
        g = lz[:, :, None] * ds if c is not None else None
        return np.broadcast_to(lz, s.shape), lz * s, g


class SlafLuminance(LobeLuminance):
    """``lm_slaf.cl``: Y ~ T_v lz (d + sum_k s_k), the view scales T_v the linear
    coefficients (one group per view), the diffuse luminance d held."""

    def parts(self, theta: np.ndarray, c: np.ndarray | None = None):
        s, ds = lobes(theta, self.w)
        lz = self.lz[None]
        g = (lz * c)[:, :, None] * ds if c is not None else None
        return lz * (self.held + s), np.zeros_like(s), g


class RfLuminance(LobeLuminance):
    """``lm_rf.cl``: Y ~ lz (d + sum_k s_k) over one view's lights, d held, no linear
    coefficient."""

    linear = False

    def parts(self, theta: np.ndarray, c: np.ndarray | None = None):
        s, ds = lobes(theta, self.w)
        lz = self.lz[None]
        g = lz[:, :, None] * ds if c is not None else None
        return np.zeros_like(s), lz * (self.held + s), g
