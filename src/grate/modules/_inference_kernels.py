"""Numba kernels that run a network part's whole forward pass in one call, for decisions.

A decision evaluates the actor on one graph of a few hundred nodes at ``D = 32``: dozens of
products of ``(T, 32)`` blocks and as many norms and element-wise ops, each of which costs
torch more in dispatch than in arithmetic. Here a part's pass is compiled code from input to
output, with the products as BLAS calls (numba's ``np.dot``) and the norms, biases, residuals
and attention as loops:

* :func:`encoder_inference` -- :class:`grate.modules.ariadne.AriadneEncoder`;
* :func:`pointer_inference` -- :class:`grate.modules.pointer.PointerDecoder` with its
  context query, for one graph.

No gradients: the modules call these only when none is wanted. Weights are stored
input-major (``y = x @ w + b``) and stacked over layers; every array shares the input's
dtype; outputs are new arrays.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from grate.modules._attention_kernels import _forward_rows
from grate.modules._gated_kernels import _OPTS



@njit(**_OPTS)
def _layer_norm(x, gamma, beta, eps, out):  # pragma: no cover
    """``out = LayerNorm(x)`` over the rows of ``x (T, D)`` (biased variance, as torch)."""
    t, d = x.shape
    for i in range(t):
        mean = x.dtype.type(0.0)
        for c in range(d):
            mean += x[i, c]
        mean /= d
        var = x.dtype.type(0.0)
        for c in range(d):
            u = x[i, c] - mean
            var += u * u
        inv = x.dtype.type(1.0) / math.sqrt(var / d + eps)
        for c in range(d):
            out[i, c] = (x[i, c] - mean) * inv * gamma[c] + beta[c]


@njit(**_OPTS)
def _add_bias(y, bias, relu):  # pragma: no cover
    """``y += bias`` per row, then ``max(y, 0)`` if ``relu``."""
    zero = y.dtype.type(0.0)
    t, d = y.shape
    for i in range(t):
        for c in range(d):
            v = y[i, c] + bias[c]
            y[i, c] = max(v, zero) if relu else v


@njit(**_OPTS)
def _add_residual(h, y, bias):  # pragma: no cover
    """``h += y + bias`` per row."""
    t, d = h.shape
    for i in range(t):
        for c in range(d):
            h[i, c] += y[i, c] + bias[c]


@njit(**_OPTS)
def encoder_inference(
    x, w_in, b_in, attn_gamma, attn_beta, w_qkv, b_qkv, w_out, b_out,
    mlp_gamma, mlp_beta, w_fc1, b_fc1, w_fc2, b_fc2, norm_gamma, norm_beta,
    kptr, ksrc, num_heads, eps,
):  # pragma: no cover
    """The forward pass of :class:`grate.modules.ariadne.AriadneEncoder`.

    Per layer ``l``: ``h += out(Attn_N(LN(h)))``, then ``h += fc2(relu(fc1(LN(h))))``; the
    result is ``LN(h)``. ``Attn_N`` is the neighbour attention over the key lists ``kptr``,
    ``ksrc`` (:func:`grate.modules._attention_kernels.key_lists`).

    **Shapes:** ``x (T, F)``; ``w_in (F, D)``, ``b_in (D,)``; per layer ``attn_gamma,
    attn_beta, b_out, mlp_gamma, mlp_beta, b_fc2 (L, D)``, ``w_qkv (L, D, 3 D)``,
    ``b_qkv (L, 3 D)``, ``w_out (L, D, D)``, ``w_fc1 (L, D, M)``, ``b_fc1 (L, M)``,
    ``w_fc2 (L, M, D)``; ``norm_gamma, norm_beta (D,)``; ``kptr (T + 1,)``, ``ksrc (E,)``
    → ``(T, D)``.
    """
    t = x.shape[0]
    d = w_in.shape[1]
    dtype = x.dtype
    h = np.empty((t, d), dtype=dtype)
    np.dot(x, w_in, h)
    _add_bias(h, b_in, False)
    normed = np.empty((t, d), dtype=dtype)
    y = np.empty((t, d), dtype=dtype)
    attended = np.empty((t, d), dtype=dtype)
    qkv = np.empty((t, 3 * d), dtype=dtype)
    hidden = np.empty((t, w_fc1.shape[2]), dtype=dtype)
    edges = ksrc.shape[0]
    weights = np.empty(edges * num_heads, dtype=dtype)
    scale = 1.0 / math.sqrt(d // num_heads)
    for layer in range(w_qkv.shape[0]):
        _layer_norm(h, attn_gamma[layer], attn_beta[layer], eps, normed)
        np.dot(normed, w_qkv[layer], qkv)
        _add_bias(qkv, b_qkv[layer], False)
        _forward_rows(0, t, qkv.ravel(), kptr, ksrc, attended.ravel(), weights, 1, t, edges, d, num_heads, scale)
        np.dot(attended, w_out[layer], y)
        _add_residual(h, y, b_out[layer])
        _layer_norm(h, mlp_gamma[layer], mlp_beta[layer], eps, normed)
        np.dot(normed, w_fc1[layer], hidden)
        _add_bias(hidden, b_fc1[layer], True)
        np.dot(hidden, w_fc2[layer], y)
        _add_residual(h, y, b_fc2[layer])
    out = np.empty((t, d), dtype=dtype)
    _layer_norm(h, norm_gamma, norm_beta, eps, out)
    return out


@njit(**_OPTS)
def pointer_inference(
    h, current, slot_nodes, action_mask,
    q_gamma, q_beta, kv_gamma, kv_beta, w_q_attn, b_q_attn, w_kv, b_kv, w_o, b_o,
    mlp_gamma, mlp_beta, w_fc1, b_fc1, w_fc2, b_fc2, w_combine, b_combine, w_q, w_k,
    num_heads, eps, tanh_clip, neg_inf,
):  # pragma: no cover
    """The logits of :class:`grate.modules.pointer.PointerDecoder` (with context) for one graph.

    ``c = h_c + Attn(LN_q(h_c), LN_kv(h))`` over every node, ``c += MLP(LN(c))``,
    ``u = W_combine [h_c | c] + b``, then ``C tanh((W_q u) . (W_k h_s) / sqrt(D))`` per slot
    ``s`` and ``neg_inf`` where ``action_mask`` is False.

    **Shapes:** ``h (T, D)``; ``slot_nodes (K,)`` node per slot, ``action_mask (K,)`` bool;
    ``w_q_attn, w_o, w_q, w_k (D, D)``, ``w_kv (D, 2 D)``, ``w_fc1 (D, M)``, ``w_fc2 (M, D)``,
    ``w_combine (2 D, D)``, biases and norm parameters of the matching widths → ``(K,)``.
    """
    t, d = h.shape
    dtype = h.dtype
    dh = d // num_heads
    h_c = h[current:current + 1].copy()  # (1, D)
    normed = np.empty((t, d), dtype=dtype)
    _layer_norm(h, kv_gamma, kv_beta, eps, normed)
    kv = np.dot(normed, w_kv)  # (T, 2D): keys then values
    _add_bias(kv, b_kv, False)
    qn = np.empty((1, d), dtype=dtype)
    _layer_norm(h_c, q_gamma, q_beta, eps, qn)
    q = np.dot(qn, w_q_attn)
    _add_bias(q, b_q_attn, False)
    attended = np.zeros((1, d), dtype=dtype)
    scores = np.empty(t, dtype=dtype)
    scale = 1.0 / math.sqrt(dh)
    for head in range(num_heads):
        lo = head * dh
        best = -np.inf
        for j in range(t):
            s = dtype.type(0.0)
            for c in range(dh):
                s += q[0, lo + c] * kv[j, lo + c]
            s *= scale
            scores[j] = s
            best = max(best, s)
        total = dtype.type(0.0)
        for j in range(t):
            scores[j] = math.exp(scores[j] - best)
            total += scores[j]
        for j in range(t):
            weight = scores[j] / total
            for c in range(dh):
                attended[0, lo + c] += weight * kv[j, d + lo + c]
    context = h_c.copy()
    _add_residual(context, np.dot(attended, w_o), b_o)
    cn = np.empty((1, d), dtype=dtype)
    _layer_norm(context, mlp_gamma, mlp_beta, eps, cn)
    hidden = np.dot(cn, w_fc1)
    _add_bias(hidden, b_fc1, True)
    _add_residual(context, np.dot(hidden, w_fc2), b_fc2)
    both = np.empty((1, 2 * d), dtype=dtype)
    both[0, :d] = h_c[0]
    both[0, d:] = context[0]
    u = np.dot(both, w_combine)
    _add_bias(u, b_combine, False)
    query = np.dot(u, w_q)[0]  # (D,)
    slots = slot_nodes.shape[0]
    rows = np.empty((slots, d), dtype=dtype)
    for s in range(slots):
        rows[s] = h[slot_nodes[s]]
    keys = np.dot(rows, w_k)  # (K, D)
    logits = np.empty(slots, dtype=dtype)
    inv = 1.0 / math.sqrt(d)
    for s in range(slots):
        if action_mask[s]:
            score = dtype.type(0.0)
            for c in range(d):
                score += query[c] * keys[s, c]
            logits[s] = tanh_clip * math.tanh(score * inv)
        else:
            logits[s] = neg_inf
    return logits
