"""Numba kernels for the fused gated message passing of :mod:`grate.modules.resgated`.

Edges are given twice: as CSR over targets (``ptr``, ``src``: the sources sending to target
``i`` are ``src[ptr[i]:ptr[i + 1]]``) and transposed, as CSR over sources (``tptr``, ``tdst``).
Every loop is parallel over the node that *owns* the reduction, so no two threads write the
same row and no atomics are needed.

Two variants of each kernel:

* ``*_factored`` take ``a = exp(-k)`` and ``b = exp(-q)`` and compute the gate as
  ``1 / (1 + a_i * b_j)`` (no exponential per edge; the loops vectorise).
* ``*_exact`` take ``k`` and ``q`` and evaluate ``1 / (1 + exp(-(k_i + q_j)))`` per edge; used
  when a pre-activation is large enough for the factored form to overflow.

All arrays are C-contiguous; node arrays are ``(T, D)``; outputs are overwritten.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

# Fast-math without the no-NaN / no-Inf assumptions: reassociation lets the channel loops
# vectorise, while the exact kernels stay well defined at large pre-activations.
_FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}
_OPTS = dict(parallel=True, fastmath=_FASTMATH, cache=True, nogil=True)
# Clamp of the exact kernels' exponent: e^80 is finite in float32 and the sigmoid is already
# 1 (or ~1e-35) there.
_EXP_CLAMP = 80.0


def set_threads(n: int) -> None:
    """Use ``n`` numba threads (capped at numba's pool size)."""
    n = max(1, min(int(n), numba.config.NUMBA_NUM_THREADS))
    if numba.get_num_threads() != n:
        numba.set_num_threads(n)


@njit(**_OPTS)
def forward_factored(a, b, v, ptr, src, out):  # pragma: no cover - compiled
    t, d = a.shape
    one = a.dtype.type(1.0)
    for i in prange(t):
        o = out[i]
        ai = a[i]
        for c in range(d):
            o[c] = 0.0
        for e in range(ptr[i], ptr[i + 1]):
            j = src[e]
            bj = b[j]
            vj = v[j]
            for c in range(d):
                o[c] += vj[c] / (one + ai[c] * bj[c])


@njit(**_OPTS)
def forward_exact(k, q, v, ptr, src, out):  # pragma: no cover - compiled
    t, d = k.shape
    one = k.dtype.type(1.0)
    for i in prange(t):
        o = out[i]
        ki = k[i]
        for c in range(d):
            o[c] = 0.0
        for e in range(ptr[i], ptr[i + 1]):
            j = src[e]
            qj = q[j]
            vj = v[j]
            for c in range(d):
                o[c] += vj[c] / (one + np.exp(min(max(-(ki[c] + qj[c]), -_EXP_CLAMP), _EXP_CLAMP)))


@njit(**_OPTS)
def backward_factored(a, b, v, go, ptr, src, tptr, tdst, dk, dq, dv):  # pragma: no cover
    t, d = a.shape
    one = a.dtype.type(1.0)
    # dL/dk_i = sum_j go_i * v_j * g_ij (1 - g_ij), reduced per target i.
    for i in prange(t):
        o = dk[i]
        ai = a[i]
        gi = go[i]
        for c in range(d):
            o[c] = 0.0
        for e in range(ptr[i], ptr[i + 1]):
            j = src[e]
            bj = b[j]
            vj = v[j]
            for c in range(d):
                g = one / (one + ai[c] * bj[c])
                o[c] += vj[c] * (g - g * g)
        for c in range(d):
            o[c] *= gi[c]
    # dL/dq_j = v_j * sum_i go_i g_ij (1 - g_ij) and dL/dv_j = sum_i go_i g_ij, per source j.
    for j in prange(t):
        oq = dq[j]
        ov = dv[j]
        bj = b[j]
        vj = v[j]
        for c in range(d):
            oq[c] = 0.0
            ov[c] = 0.0
        for e in range(tptr[j], tptr[j + 1]):
            i = tdst[e]
            ai = a[i]
            gi = go[i]
            for c in range(d):
                g = one / (one + ai[c] * bj[c])
                ov[c] += gi[c] * g
                oq[c] += gi[c] * (g - g * g)
        for c in range(d):
            oq[c] *= vj[c]


@njit(**_OPTS)
def backward_exact(k, q, v, go, ptr, src, tptr, tdst, dk, dq, dv):  # pragma: no cover
    t, d = k.shape
    one = k.dtype.type(1.0)
    for i in prange(t):
        o = dk[i]
        ki = k[i]
        gi = go[i]
        for c in range(d):
            o[c] = 0.0
        for e in range(ptr[i], ptr[i + 1]):
            j = src[e]
            qj = q[j]
            vj = v[j]
            for c in range(d):
                g = one / (one + np.exp(min(max(-(ki[c] + qj[c]), -_EXP_CLAMP), _EXP_CLAMP)))
                o[c] += vj[c] * (g - g * g)
        for c in range(d):
            o[c] *= gi[c]
    for j in prange(t):
        oq = dq[j]
        ov = dv[j]
        qj = q[j]
        vj = v[j]
        for c in range(d):
            oq[c] = 0.0
            ov[c] = 0.0
        for e in range(tptr[j], tptr[j + 1]):
            i = tdst[e]
            ki = k[i]
            gi = go[i]
            for c in range(d):
                g = one / (one + np.exp(min(max(-(ki[c] + qj[c]), -_EXP_CLAMP), _EXP_CLAMP)))
                ov[c] += gi[c] * g
                oq[c] += gi[c] * (g - g * g)
        for c in range(d):
            oq[c] *= vj[c]
