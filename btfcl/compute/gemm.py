"""Batched float32 matrix products on OpenCL (``kernels/gemm.cl``) with a float64 reference.

``Gemm.nt`` computes ``A @ B.T`` for operands contiguous along the shared axis, with a leading
batch axis, and returns float64 sums of float32 partial products over chunks of the shared
axis, so accuracy does not degrade with its length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from btfcl.compute.device import Device, get_device
from btfcl.core.errors import ShapeError
from btfcl.core.memory import aligned_empty, is_aligned

SPLIT = 1024      # default shared-axis chunk of one float32 partial sum in ``nt``


def _batched(x: np.ndarray, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float32)
    if x.ndim == 2:
        x = x[None]
    if x.ndim != 3:
        raise ShapeError(f"{name} must have shape (M, K) or (batch, M, K), got {x.shape}")
    return x


def _padded(x: np.ndarray, width: int) -> np.ndarray:
    """An aligned float32 array with the last axis zero-padded to a multiple of ``width``
    (``x`` itself when it already is one)."""
    extra = -x.shape[-1] % width
    if extra == 0 and is_aligned(x):
        return x
    padded = aligned_empty((*x.shape[:-1], x.shape[-1] + extra))
    padded[..., : x.shape[-1]] = x
    padded[..., x.shape[-1]:] = 0
    return padded


@dataclass(frozen=True)
class Operand:
    """A matrix batch held on the device, rows zero-padded to the vector width.

    ``shape`` is the logical (batch, rows, k); the buffer holds (batch, rows, padded_k).
    """

    buffer: cl.Buffer
    shape: tuple[int, int, int]
    padded_k: int
    host: np.ndarray | None = None     # the array a CPU buffer uses in place


class Gemm:
    """Matrix products on one OpenCL device; programs are built once per device.

    Parameters
    ----------
    device : Device, optional
        Default: the shared default device (:func:`btfcl.compute.device.get_device`).
    vector_width : int, optional
        Elements per vector load; default: the device profile's ``gemm_width`` (8 on CPUs,
        AVX2 registers; 4 on GPUs).
    """

    def __init__(self, device: Device | None = None, vector_width: int | None = None,
                 block: tuple[int, int] = (2, 4)):
        self.device = device or get_device()
        self.vw = vector_width or self.device.profile.gemm_width
        self.tm, self.tn = block
        program = self.device.program("gemm", {"VW": self.vw, "TM": self.tm, "TN": self.tn})
        self._nt = cl.Kernel(program, "gemm_nt")

    def _buffer(self, array: np.ndarray) -> cl.Buffer:
        mf = cl.mem_flags
        return cl.Buffer(self.device.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=array)

    def upload(self, a: np.ndarray) -> Operand:
        """Keep ``a`` (M, K) or (batch, M, K) on the device for repeated :meth:`nt` calls.

        Where the profile says so (CPUs), the buffer uses the (padded) host array in place
        instead of a copy.
        """
        a = _batched(a, "a")
        padded = _padded(a, self.vw)
        if self.device.profile.host_pointer:
            mf = cl.mem_flags
            buffer = cl.Buffer(self.device.context, mf.READ_ONLY | mf.USE_HOST_PTR,
                               hostbuf=padded)
            return Operand(buffer, a.shape, padded.shape[2], padded)
        return Operand(self._buffer(padded), a.shape, padded.shape[2])

    def nt(self, a: np.ndarray | Operand, b: np.ndarray | Operand | None = None,
           split: int = SPLIT, offsets: np.ndarray | None = None) -> np.ndarray:
        """``a @ b.T`` per batch: a (batch, M, K), b (batch, N, K) -> float64 (batch, M, N).

        Without ``b``, the Gram matrices ``a @ a.T`` (``a`` is uploaded once, and only the
        upper triangle is computed). ``split``
        (a multiple of the vector width) is the length of each float32 partial sum; shorter
        chunks keep the operands in cache when M and N are small. Operands may be arrays or
        :meth:`upload` results. ``offsets`` (batch, K) are subtracted from every row of both
        operands first (column centring).
        """
        gram = b is None
        a = a if isinstance(a, Operand) else self.upload(a)
        b = a if gram else b if isinstance(b, Operand) else self.upload(b)
        if a.shape[0] != b.shape[0] or a.shape[2] != b.shape[2]:
            raise ShapeError(f"nt: shapes {a.shape} and {b.shape} do not match")
        if split % self.vw:
            raise ShapeError(f"split {split} must be a multiple of {self.vw}")
        batch, m, n, k = a.shape[0], a.shape[1], b.shape[1], a.padded_k
        split = min(split, k)
        splits = -(-k // split)
        out = np.empty((batch * splits, m, n), dtype=np.float32)
        c = cl.Buffer(self.device.context, cl.mem_flags.WRITE_ONLY, size=out.nbytes)
        if gram:   # the skipped lower blocks then read back as zeros
            cl.enqueue_fill_buffer(self.device.queue, c, np.float32(0), 0, out.nbytes)
        grid = (-(-n // self.tn), -(-m // self.tm), batch * splits)
        if offsets is not None:
            offsets = _padded(np.asarray(offsets, dtype=np.float32).reshape(batch, 1, -1),
                              self.vw)
            if offsets.shape[2] != k:
                raise ShapeError(f"nt: offsets of length {offsets.shape[2]} for K = {k}")
        centre = self._buffer(offsets if offsets is not None else np.zeros(self.vw, "f4"))
        self.device.launch(self._nt, grid, a.buffer, b.buffer, c,
                 np.int32(m), np.int32(n), np.int32(k), np.int32(k), np.int32(k),
                 np.int32(split), np.int64(m * k), np.int64(n * k), np.int32(splits),
                 np.int32(offsets is not None), centre, np.int32(gram))
        cl.enqueue_copy(self.device.queue, out, c)
        result = out.reshape(batch, splits, m, n).sum(axis=1, dtype=np.float64)
        if gram:   # mirror the computed upper triangle
            upper = np.triu(result)
            result = upper + np.triu(upper, 1).transpose(0, 2, 1)
        return result


def nt_reference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """float64 ``a @ b.T`` per batch, the reference of :meth:`Gemm.nt`."""
    a, b = _batched(a, "a"), _batched(b, "b")
    return np.einsum("bmk,bnk->bmn", a.astype(np.float64), b.astype(np.float64))
