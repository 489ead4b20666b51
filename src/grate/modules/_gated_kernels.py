"""Numba kernels for the fused gated message passing of :mod:`grate.modules.resgated`.

Edges are given twice: as CSR over targets (``ptr``, ``src``: the sources sending to target
``i`` are ``src[ptr[i]:ptr[i + 1]]``) and transposed, as CSR over sources (``tptr``, ``tdst``).
Each kernel's parallel loop runs over the node that *owns* the reduction, so no two threads
write the same row and no atomics are needed.

Threads: numba's OpenMP threading layer (its default where TBB is not installed) resolves to
the OpenMP runtime torch already loaded, so kernels and torch ops share one thread team and
never compete for cores. (A separate Python thread pool was measured slower than one thread:
its workers fought torch's spinning OpenMP workers for the cores.) :func:`run_parallel`
keeps numba's and torch's thread counts in step.

The gate is evaluated in factored form, ``sigmoid(k_i + q_j) = 1 / (1 + a_i b_j)`` with
``a = exp(-k)`` and ``b = exp(-q)`` precomputed per node: no exponential per edge, and the
channel loops vectorise. (The caller falls back to an exact per-edge sigmoid when a
pre-activation is large enough for the factored form to overflow.)

Layout: ``G`` independent parameter sets ("groups", e.g. the twin critics under vmap) share
one call, group-major. ``p`` is the ``(G, T, 4 D)`` output of the fused linear map, rows
``[k | q | v | skip]``; the gate terms are ``x = exp(-[k | q])``, ``(G, T, 2 D)``; the output
``out = skip + aggregate`` and its gradient ``go`` are ``(G, T, D)``; the gradient ``dp`` has
``p``'s layout.

All arrays are flat views of C-contiguous arrays (flat indexing lets the channel loops
vectorise); outputs are overwritten.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

# Fast-math without the no-NaN / no-Inf assumptions: reassociation and contraction let the
# channel loops vectorise; IEEE special values keep their meaning.
_FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}
# error_model="numpy": IEEE division without the zero-division check of Python semantics;
# that check is a branch in the channel loop and stops it from vectorising (~4x slower).
_OPTS = dict(fastmath=_FASTMATH, error_model="numpy", cache=True, nogil=True)
_PAR_OPTS = dict(_OPTS, parallel=True)

# Below this many nodes (a single decision) one thread beats starting a parallel region.
_MIN_PARALLEL_NODES = 2048
_CHUNKS_PER_THREAD = 4


def run_parallel(kernel: str, n: int, threads: int, *args) -> None:
    """Run kernel ``kernel`` (``"forward"``, ``"backward_targets"``, ``"backward_sources"``)
    over nodes ``[0, n)``, on ``threads`` numba threads (pass torch's thread count)."""
    rows, parallel = _KERNELS[kernel]
    dispatch(rows, parallel, n, threads, *args)


def dispatch(rows, parallel, n: int, threads: int, *args) -> None:
    """Run ``rows(0, n, *args)`` serially, or ``parallel(n, chunks, *args)`` over node chunks.

    With numba's OpenMP threading layer the kernels run on the same OpenMP runtime and thread
    team as torch, so the two never compete for cores. Starting that layer (on numba's first
    threading call) resets the process-wide OpenMP thread count to numba's pool size, so
    torch's count is put back afterwards.
    """
    requested = max(1, int(threads))
    use = min(requested, numba.config.NUMBA_NUM_THREADS)
    if n < _MIN_PARALLEL_NODES or use == 1:
        rows(0, n, *args)
        return
    import torch

    if numba.get_num_threads() != use:
        numba.set_num_threads(use)
    parallel(n, use * _CHUNKS_PER_THREAD, *args)
    if torch.get_num_threads() != requested:
        torch.set_num_threads(requested)


# Index arithmetic is unsigned throughout: with signed indices numba emits a negative-index
# wraparound branch per access, which stops the channel loops from vectorising.
_u = np.uint64


@njit(**_OPTS)
def _forward_rows(lo, hi, x, p, ptr, src, out, groups, t, d):  # pragma: no cover
    """out_i = skip_i + sum_j v_j / (1 + a_i b_j) for targets i in [lo, hi)."""
    one = p.dtype.type(1.0)
    groups, t, d = _u(groups), _u(t), _u(d)
    pr, xr = _u(4) * d, _u(2) * d  # row strides of p and x (out: d)
    for ii in range(lo, hi):
        i = _u(ii)
        for g in range(groups):
            pg, xg, og = g * t * pr, g * t * xr, g * t * d  # group offsets
            ka = xg + i * xr
            oo = og + i * d
            so = pg + i * pr + _u(3) * d
            for c in range(d):
                out[oo + c] = p[so + c]  # the skip term W_1 h_i (+ bias)
            for e in range(ptr[ii], ptr[ii + 1]):
                j = _u(src[e])
                qb = xg + j * xr + d
                vb = pg + j * pr + _u(2) * d
                for c in range(d):
                    out[oo + c] += p[vb + c] / (one + x[ka + c] * x[qb + c])


@njit(**_OPTS)
def _backward_targets_rows(lo, hi, x, p, go, ptr, src, dp, groups, t, d):  # pragma: no cover
    """dL/dk_i = go_i * sum_j v_j g_ij (1 - g_ij) and dL/dskip_i = go_i, for i in [lo, hi)."""
    one = p.dtype.type(1.0)
    groups, t, d = _u(groups), _u(t), _u(d)
    pr, xr = _u(4) * d, _u(2) * d
    for ii in range(lo, hi):
        i = _u(ii)
        for g in range(groups):
            pg, xg, og = g * t * pr, g * t * xr, g * t * d
            ka = xg + i * xr
            dk = pg + i * pr
            gi = og + i * d
            for c in range(d):
                dp[dk + c] = 0.0
            for e in range(ptr[ii], ptr[ii + 1]):
                j = _u(src[e])
                qb = xg + j * xr + d
                vb = pg + j * pr + _u(2) * d
                for c in range(d):
                    s = one / (one + x[ka + c] * x[qb + c])
                    dp[dk + c] += p[vb + c] * (s - s * s)
            for c in range(d):
                dp[dk + c] *= go[gi + c]
                dp[dk + _u(3) * d + c] = go[gi + c]  # d out / d skip = 1


@njit(**_OPTS)
def _backward_sources_rows(lo, hi, x, p, go, tptr, tdst, dp, groups, t, d):  # pragma: no cover
    """dL/dq_j = v_j * sum_i go_i g_ij (1 - g_ij) and dL/dv_j = sum_i go_i g_ij, j in [lo, hi)."""
    one = p.dtype.type(1.0)
    groups, t, d = _u(groups), _u(t), _u(d)
    pr, xr = _u(4) * d, _u(2) * d
    for jj in range(lo, hi):
        j = _u(jj)
        for g in range(groups):
            pg, xg, og = g * t * pr, g * t * xr, g * t * d
            qb = xg + j * xr + d
            dq = pg + j * pr + d
            dv = dq + d  # also the offset of v_j in p (dp has p's layout)
            for c in range(d):
                dp[dq + c] = 0.0
                dp[dv + c] = 0.0
            for e in range(tptr[jj], tptr[jj + 1]):
                i = _u(tdst[e])
                ka = xg + i * xr
                gi = og + i * d
                for c in range(d):
                    s = one / (one + x[ka + c] * x[qb + c])
                    dp[dv + c] += go[gi + c] * s
                    dp[dq + c] += go[gi + c] * (s - s * s)
            for c in range(d):
                dp[dq + c] *= p[dv + c]



# Parallel drivers: prange over node chunks, each handled by the serial row kernel above.


@njit(**_PAR_OPTS)
def _forward_parallel(n, chunks, x, p, ptr, src, out, groups, t, d):  # pragma: no cover
    for c in prange(chunks):
        _forward_rows(c * n // chunks, (c + 1) * n // chunks, x, p, ptr, src, out, groups, t, d)


@njit(**_PAR_OPTS)
def _backward_targets_parallel(n, chunks, x, p, go, ptr, src, dp, groups, t, d):  # pragma: no cover
    for c in prange(chunks):
        _backward_targets_rows(c * n // chunks, (c + 1) * n // chunks, x, p, go, ptr, src, dp, groups, t, d)


@njit(**_PAR_OPTS)
def _backward_sources_parallel(n, chunks, x, p, go, tptr, tdst, dp, groups, t, d):  # pragma: no cover
    for c in prange(chunks):
        _backward_sources_rows(c * n // chunks, (c + 1) * n // chunks, x, p, go, tptr, tdst, dp, groups, t, d)


_KERNELS = {
    "forward": (_forward_rows, _forward_parallel),
    "backward_targets": (_backward_targets_rows, _backward_targets_parallel),
    "backward_sources": (_backward_sources_rows, _backward_sources_parallel),
}
