"""Numba kernels for the fused neighbour attention of :mod:`grate.modules.ariadne`.

Each node ``i`` attends to its key set ``S(i)`` (itself and its distinct neighbours), given
as CSR over the attending node: the keys of ``i`` are ``ksrc[kptr[i]:kptr[i + 1]]``, and key
edge ``e`` is that list's ``e``-th entry overall. The transposed lists (``tptr``; per entry
the key edge ``tedge`` and its attending node ``ttgt``) group the same edges by key node, so
the gradients of keys and values are reduced by the thread that owns the key node: no two
threads write the same row and no atomics are needed.

Layout (as in :mod:`grate.modules._gated_kernels`): ``G`` independent parameter sets share
one call, group-major. ``p`` is the ``(G, T, 3 D)`` output of the joint projection, rows
``[q | k | v]``, each block ``H`` heads of ``D / H`` channels; the output and its gradient
``go`` are ``(G, T, D)``; the attention weights ``w`` and the scratch ``ds`` (the scaled
gradient of the scores) are ``(G, E, H)``; the gradient ``dp`` has ``p``'s layout. The
``(E, D)`` gathered keys and values of a tensor implementation are never formed: on a CPU
their memory traffic, not the arithmetic, is the cost of the layer.

All arrays are flat views of C-contiguous arrays; outputs are overwritten.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from grate.modules._gated_kernels import _OPTS, _PAR_OPTS, _u, dispatch


@njit(**_OPTS)
def _forward_rows(lo, hi, p, kptr, ksrc, out, w, groups, t, e_total, d, h, scale):  # pragma: no cover
    """out_i = sum_{j in S(i)} softmax_j(scale q_i . k_j) v_j per head, for i in [lo, hi).

    Two passes over the keys of ``i``: the scores (kept in ``w``) and their maximum, then the
    weights and the weighted values. Each pass reads one half of the key rows ``[k_j | v_j]``,
    so nothing is read twice, and neither loop branches per key (a one-pass running maximum,
    which rescales the accumulated values whenever it grows, measured ~30 % slower).
    """
    sc = p.dtype.type(scale)
    one = p.dtype.type(1.0)
    groups, t, e_total, d, h = _u(groups), _u(t), _u(e_total), _u(d), _u(h)
    dh = d // h
    pr = _u(3) * d
    for ii in range(lo, hi):
        i = _u(ii)
        first, last = _u(kptr[ii]), _u(kptr[ii + 1])
        for g in range(groups):
            pg, og, wg = g * t * pr, g * t * d, g * e_total * h
            for hh in range(h):
                qo = pg + i * pr + hh * dh
                ho = og + i * d + hh * dh
                best = p.dtype.type(-math.inf)
                for e in range(first, last):
                    kb = pg + _u(ksrc[e]) * pr + d + hh * dh
                    s = p.dtype.type(0.0)
                    for c in range(dh):
                        s += p[qo + c] * p[kb + c]
                    s *= sc
                    w[wg + e * h + hh] = s
                    best = max(best, s)
                z = p.dtype.type(0.0)
                for e in range(first, last):
                    at = wg + e * h + hh
                    we = math.exp(w[at] - best)
                    w[at] = we
                    z += we
                inv = one / z
                for c in range(dh):
                    out[ho + c] = 0.0
                for e in range(first, last):
                    at = wg + e * h + hh
                    we = w[at] * inv
                    w[at] = we
                    vb = pg + _u(ksrc[e]) * pr + _u(2) * d + hh * dh
                    for c in range(dh):
                        out[ho + c] += we * p[vb + c]


@njit(**_OPTS)
def _backward_targets_rows(lo, hi, p, go, w, kptr, ksrc, dp, ds, groups, t, e_total, d, h, scale):  # pragma: no cover
    """ds_ij = scale w_ij (go_i . v_j - sum_l w_il go_i . v_l) and dq_i = sum_j ds_ij k_j."""
    sc = p.dtype.type(scale)
    groups, t, e_total, d, h = _u(groups), _u(t), _u(e_total), _u(d), _u(h)
    dh = d // h
    pr = _u(3) * d
    for ii in range(lo, hi):
        i = _u(ii)
        first, last = kptr[ii], kptr[ii + 1]
        for g in range(groups):
            pg, og, wg = g * t * pr, g * t * d, g * e_total * h
            dq = pg + i * pr
            for c in range(d):
                dp[dq + c] = 0.0
            for hh in range(h):
                gi = og + i * d + hh * dh
                mean = p.dtype.type(0.0)
                for e in range(first, last):
                    vb = pg + _u(ksrc[e]) * pr + _u(2) * d + hh * dh
                    gv = p.dtype.type(0.0)
                    for c in range(dh):
                        gv += go[gi + c] * p[vb + c]
                    ds[wg + _u(e) * h + hh] = gv
                    mean += w[wg + _u(e) * h + hh] * gv
                for e in range(first, last):
                    at = wg + _u(e) * h + hh
                    dse = sc * w[at] * (ds[at] - mean)
                    ds[at] = dse
                    kb = pg + _u(ksrc[e]) * pr + d + hh * dh
                    for c in range(dh):
                        dp[dq + hh * dh + c] += dse * p[kb + c]


@njit(**_OPTS)
def _backward_sources_rows(lo, hi, p, go, w, ds, tptr, tedge, ttgt, dp, groups, t, e_total, d, h):  # pragma: no cover
    """dk_j = sum_{i: j in S(i)} ds_ij q_i and dv_j = sum_i w_ij go_i, for j in [lo, hi)."""
    groups, t, e_total, d, h = _u(groups), _u(t), _u(e_total), _u(d), _u(h)
    dh = d // h
    pr = _u(3) * d
    for jj in range(lo, hi):
        j = _u(jj)
        for g in range(groups):
            pg, og, wg = g * t * pr, g * t * d, g * e_total * h
            dk = pg + j * pr + d
            dv = dk + d
            for c in range(d):
                dp[dk + c] = 0.0
                dp[dv + c] = 0.0
            for r in range(tptr[jj], tptr[jj + 1]):
                e = _u(tedge[r])
                i = _u(ttgt[r])
                qi = pg + i * pr
                gi = og + i * d
                for hh in range(h):
                    dse = ds[wg + e * h + hh]
                    we = w[wg + e * h + hh]
                    o = hh * dh
                    for c in range(dh):
                        dp[dk + o + c] += dse * p[qi + o + c]
                        dp[dv + o + c] += we * go[gi + o + c]


@njit(**_PAR_OPTS)
def _forward_parallel(n, chunks, p, kptr, ksrc, out, w, groups, t, e_total, d, h, scale):  # pragma: no cover
    for c in prange(chunks):
        _forward_rows(c * n // chunks, (c + 1) * n // chunks, p, kptr, ksrc, out, w, groups, t, e_total, d, h, scale)


@njit(**_PAR_OPTS)
def _backward_targets_parallel(n, chunks, p, go, w, kptr, ksrc, dp, ds, groups, t, e_total, d, h, scale):  # pragma: no cover
    for c in prange(chunks):
        _backward_targets_rows(
            c * n // chunks, (c + 1) * n // chunks, p, go, w, kptr, ksrc, dp, ds, groups, t, e_total, d, h, scale
        )


@njit(**_PAR_OPTS)
def _backward_sources_parallel(n, chunks, p, go, w, ds, tptr, tedge, ttgt, dp, groups, t, e_total, d, h):  # pragma: no cover
    for c in prange(chunks):
        _backward_sources_rows(
            c * n // chunks, (c + 1) * n // chunks, p, go, w, ds, tptr, tedge, ttgt, dp, groups, t, e_total, d, h
        )


@njit(cache=True, nogil=True)
def key_lists(table, valid):  # pragma: no cover
    """The key sets ``S(i)`` as CSR ``(kptr (T + 1,) int64, ksrc (E,) int32)``, from the packed
    neighbour table ``table (T, K)`` and its real-edge mask ``valid (T, K)``.

    Each list holds ``i`` and its distinct neighbours, ascending: the order of
    :meth:`grate.modules.batching.GraphBatch.neighbour_keys`, so the kernels sum the keys in
    the same order as the tensor implementation. One insertion sort of at most ``K + 1``
    entries per node, where the tensor form takes two sorts of the whole table and a dozen
    ops around them.
    """
    t, k = table.shape
    keys = np.empty((t, k + 1), dtype=np.int64)
    counts = np.empty(t, dtype=np.int64)
    for i in range(t):
        keys[i, 0] = i
        n = 1
        for s in range(k):
            if not valid[i, s]:
                continue
            j = table[i, s]
            at = n
            while at > 0 and keys[i, at - 1] > j:
                at -= 1
            if at > 0 and keys[i, at - 1] == j:
                continue  # a repeat: one key
            for m in range(n, at, -1):
                keys[i, m] = keys[i, m - 1]
            keys[i, at] = j
            n += 1
        counts[i] = n
    kptr = np.zeros(t + 1, dtype=np.int64)
    for i in range(t):
        kptr[i + 1] = kptr[i] + counts[i]
    ksrc = np.empty(kptr[t], dtype=np.int32)
    for i in range(t):
        ksrc[kptr[i]:kptr[i + 1]] = keys[i, :counts[i]]
    return kptr, ksrc


_KERNELS = {
    "forward": (_forward_rows, _forward_parallel),
    "backward_targets": (_backward_targets_rows, _backward_targets_parallel),
    "backward_sources": (_backward_sources_rows, _backward_sources_parallel),
}


def run_parallel(kernel: str, n: int, threads: int, *args) -> None:
    """Run kernel ``kernel`` (``"forward"``, ``"backward_targets"``, ``"backward_sources"``)
    over nodes ``[0, n)`` on ``threads`` threads (see :func:`grate.modules._gated_kernels.dispatch`)."""
    rows, parallel = _KERNELS[kernel]
    dispatch(rows, parallel, n, threads, *args)
