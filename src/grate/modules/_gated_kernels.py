"""Numba kernels for the fused gated message passing of :mod:`grate.modules.resgated`.

Edges are given twice: as CSR over targets (``ptr``, ``src``: the sources sending to target
``i`` are ``src[ptr[i]:ptr[i + 1]]``) and transposed, as CSR over sources (``tptr``, ``tdst``).
Each kernel handles the node range ``[lo, hi)`` and loops over the node that *owns* the
reduction, so calls on disjoint ranges write disjoint rows (no atomics) and can run on
several threads at once (the kernels release the GIL; see :func:`run_parallel`).

The kernels are serial: the caller parallelises over node ranges with a plain thread pool.
numba's own ``parallel=True`` would bring its threading layer, and its OpenMP layer shares
the OpenMP runtime with torch: after a numba parallel launch torch's thread count changed and
torch's own ops slowed down by orders of magnitude.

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

import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numba import njit

# Fast-math without the no-NaN / no-Inf assumptions: reassociation and contraction let the
# channel loops vectorise; IEEE special values keep their meaning.
_FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}
# error_model="numpy": IEEE division without the zero-division check of Python semantics;
# that check is a branch in the channel loop and stops it from vectorising (~4x slower).
_OPTS = dict(fastmath=_FASTMATH, error_model="numpy", cache=True, nogil=True)

# Below this many nodes a kernel call is too short to be worth splitting across threads.
_MIN_NODES_PER_THREAD = 512

_pool: ThreadPoolExecutor | None = None
_pool_size = 0
_pool_lock = threading.Lock()


def _get_pool(workers: int) -> ThreadPoolExecutor:
    global _pool, _pool_size
    with _pool_lock:
        if _pool is None or _pool_size < workers:
            if _pool is not None:
                _pool.shutdown(wait=True)
            _pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="grate-gated")
            _pool_size = workers
        return _pool


def run_parallel(kernel: Callable, n: int, threads: int, *args) -> None:
    """Run ``kernel(lo, hi, *args)`` over ``[0, n)`` split into ``threads`` ranges.

    The calling thread takes the first range, pool threads the others; idle pool threads
    sleep on a queue (no spinning that would steal cores from torch).
    """
    threads = max(1, min(int(threads), n // _MIN_NODES_PER_THREAD))
    if threads == 1:
        kernel(0, n, *args)
        return
    bounds = np.linspace(0, n, threads + 1).astype(np.int64)
    pool = _get_pool(threads - 1)
    futures = [pool.submit(kernel, int(bounds[r]), int(bounds[r + 1]), *args) for r in range(1, threads)]
    kernel(int(bounds[0]), int(bounds[1]), *args)
    for f in futures:
        f.result()


# Index arithmetic is unsigned throughout: with signed indices numba emits a negative-index
# wraparound branch per access, which stops the channel loops from vectorising.
_u = np.uint64


@njit(**_OPTS)
def forward(lo, hi, x, p, ptr, src, out, groups, t, d):  # pragma: no cover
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
def backward_targets(lo, hi, x, p, go, ptr, src, dp, groups, t, d):  # pragma: no cover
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
def backward_sources(lo, hi, x, p, go, tptr, tdst, dp, groups, t, d):  # pragma: no cover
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
