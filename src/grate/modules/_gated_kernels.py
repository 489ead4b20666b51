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

Two variants of each kernel:

* ``*_factored`` take ``a = exp(-k)`` and ``b = exp(-q)`` and compute the gate as
  ``1 / (1 + a_i * b_j)`` (no exponential per edge; the loops vectorise).
* ``*_exact`` take ``k`` and ``q`` and evaluate ``1 / (1 + exp(-(k_i + q_j)))`` per edge; used
  when a pre-activation is large enough for the factored form to overflow.

Layout: ``G`` independent parameter sets ("groups", e.g. the twin critics folded together)
share one call. ``p`` is the ``(T, G * 4 * D)`` output of the fused linear map, one
``[k | q | v | skip]`` block of ``4 D`` columns per group. The gate terms are read from ``x``:
``x = exp(-[k | q])`` as ``(T, G * 2 * D)`` for the factored kernels (``xs = 2 D``), or ``x = p``
itself for the exact ones (``xs = 4 D``); group ``g``'s ``k`` starts at column ``g * xs`` and its
``q`` at ``g * xs + D``. The aggregate ``out`` and its gradient ``go`` are ``(T, G * D)``; the
gradient ``dp`` has ``p``'s layout (its skip columns are left untouched).

All arrays are flat views of C-contiguous arrays (flat indexing lets the channel loops
vectorise); outputs are overwritten.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numba import njit

# Fast-math without the no-NaN / no-Inf assumptions: reassociation lets the channel loops
# vectorise, while the exact kernels stay well defined at large pre-activations.
_FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}
# error_model="numpy": IEEE division without the zero-division check of Python semantics;
# that check is a branch in the channel loop and stops it from vectorising (~4x slower).
_OPTS = dict(fastmath=_FASTMATH, error_model="numpy", cache=True, nogil=True)
# Clamp of the exact kernels' exponent: e^80 is finite in float32 and the sigmoid is already
# 1 (or ~1e-35) there.
_EXP_CLAMP = 80.0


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


@njit(**_OPTS)
def _gate_factored(a, b, one):  # pragma: no cover - compiled
    return one / (one + a * b)


@njit(**_OPTS)
def _gate_exact(k, q, one):  # pragma: no cover - compiled
    return one / (one + np.exp(min(max(-(k + q), -_EXP_CLAMP), _EXP_CLAMP)))


def _make_kernels(gate):
    @njit(**_OPTS)
    def forward(lo, hi, x, p, ptr, src, out, groups, d, xs):  # pragma: no cover - compiled
        one = p.dtype.type(1.0)
        ps, os_ = 4 * d * groups, d * groups
        xr = xs * groups
        for i in range(lo, hi):
            for g in range(groups):
                ka = i * xr + g * xs
                vo = g * 4 * d + 2 * d
                oo = i * os_ + g * d
                for c in range(d):
                    out[oo + c] = 0.0
                for e in range(ptr[i], ptr[i + 1]):
                    j = src[e]
                    qb = j * xr + g * xs + d
                    vb = j * ps + vo
                    for c in range(d):
                        out[oo + c] += p[vb + c] * gate(x[ka + c], x[qb + c], one)

    @njit(**_OPTS)
    def backward_targets(lo, hi, x, p, go, ptr, src, dp, groups, d, xs):  # pragma: no cover
        # dL/dk_i = go_i * sum_j v_j g_ij (1 - g_ij)
        one = p.dtype.type(1.0)
        ps, os_ = 4 * d * groups, d * groups
        xr = xs * groups
        for i in range(lo, hi):
            for g in range(groups):
                ka = i * xr + g * xs
                vo = g * 4 * d + 2 * d
                dk = i * ps + g * 4 * d
                gi = i * os_ + g * d
                for c in range(d):
                    dp[dk + c] = 0.0
                for e in range(ptr[i], ptr[i + 1]):
                    j = src[e]
                    qb = j * xr + g * xs + d
                    vb = j * ps + vo
                    for c in range(d):
                        s = gate(x[ka + c], x[qb + c], one)
                        dp[dk + c] += p[vb + c] * (s - s * s)
                for c in range(d):
                    dp[dk + c] *= go[gi + c]

    @njit(**_OPTS)
    def backward_sources(lo, hi, x, p, go, tptr, tdst, dp, groups, d, xs):  # pragma: no cover
        # dL/dq_j = v_j * sum_i go_i g_ij (1 - g_ij);  dL/dv_j = sum_i go_i g_ij
        one = p.dtype.type(1.0)
        ps, os_ = 4 * d * groups, d * groups
        xr = xs * groups
        for j in range(lo, hi):
            for g in range(groups):
                qb = j * xr + g * xs + d
                dq = j * ps + g * 4 * d + d
                dv = dq + d
                vb = dv
                for c in range(d):
                    dp[dq + c] = 0.0
                    dp[dv + c] = 0.0
                for e in range(tptr[j], tptr[j + 1]):
                    i = tdst[e]
                    ka = i * xr + g * xs
                    gi = i * os_ + g * d
                    for c in range(d):
                        s = gate(x[ka + c], x[qb + c], one)
                        dp[dv + c] += go[gi + c] * s
                        dp[dq + c] += go[gi + c] * (s - s * s)
                for c in range(d):
                    dp[dq + c] *= p[vb + c]

    return forward, backward_targets, backward_sources


forward_factored, backward_targets_factored, backward_sources_factored = _make_kernels(_gate_factored)
forward_exact, backward_targets_exact, backward_sources_exact = _make_kernels(_gate_exact)
