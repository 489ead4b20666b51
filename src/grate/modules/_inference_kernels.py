"""Numba kernels that run a network part's whole forward pass in one call, for decisions.

A decision evaluates the actor on one graph of a few hundred nodes at ``D = 32``: dozens of
products of ``(T, 32)`` blocks and as many norms and element-wise ops, each of which costs
torch more in dispatch than in arithmetic. Here a part's pass is compiled code from input to
output, with the products as BLAS calls (numba's ``np.dot``) and the norms, biases, residuals
and attention as loops:

* :func:`ariadne_inference` -- :class:`grate.modules.ariadne.AriadneEncoder`;
* :func:`norm_linear`, :func:`add_linear`, :func:`mlp_residual`, :func:`add_gated_sum` and
  :func:`layer_norm` -- the blocks of
  :class:`grate.modules.graph_transformer.GraphTransformerEncoder` on one graph, around
  torch's fused attention and numpy's exponentials (numba's scalar exponential costs about
  ten times theirs, and a global attention takes ``T x T`` of them).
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
def _mlp_residual(h, gamma, beta, w1, b1, w2, b2, eps, normed, hidden, y):  # pragma: no cover
    """``h += fc2(relu(fc1(LN(h))))``; ``normed``, ``hidden``, ``y`` are scratch."""
    _layer_norm(h, gamma, beta, eps, normed)
    np.dot(normed, w1, hidden)
    _add_bias(hidden, b1, True)
    np.dot(hidden, w2, y)
    _add_residual(h, y, b2)


@njit(**_OPTS)
def ariadne_inference(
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
        _mlp_residual(
            h, mlp_gamma[layer], mlp_beta[layer], w_fc1[layer], b_fc1[layer], w_fc2[layer], b_fc2[layer], eps,
            normed, hidden, y,
        )
    out = np.empty((t, d), dtype=dtype)
    _layer_norm(h, norm_gamma, norm_beta, eps, out)
    return out


@njit(**_OPTS)
def add_gated_sum(h, p, gate, ptr, src):  # pragma: no cover
    """``h += ResGated``: ``h_i += skip_i + sum_j sigmoid(k_i + q_j) v_j`` over the sources
    ``j = src[ptr[i]:ptr[i + 1]]`` of target ``i``; ``p (T, 4 D)`` rows ``[k | q | v | skip]``.

    ``gate (T, 2 D)`` is ``exp(-p[:, :2 D])``, computed by the caller (numpy's vectorised
    exponential), and the gate ``1 / (1 + e^{-k_i} e^{-q_j})`` as in
    :mod:`grate.modules._gated_kernels`; if a pre-activation exceeds 40 in magnitude, where
    that product could overflow, every gate is computed per edge instead.
    """
    t = p.shape[0]
    d = p.shape[1] // 4
    one = p.dtype.type(1.0)
    factored = True
    for i in range(t):
        for c in range(2 * d):
            if abs(p[i, c]) > 40.0:
                factored = False
    for i in range(t):
        for c in range(d):
            h[i, c] += p[i, 3 * d + c]
        for e in range(ptr[i], ptr[i + 1]):
            j = src[e]
            if factored:
                for c in range(d):
                    h[i, c] += p[j, 2 * d + c] / (one + gate[i, c] * gate[j, d + c])
            else:
                for c in range(d):
                    h[i, c] += p[j, 2 * d + c] / (one + math.exp(-(p[i, c] + p[j, d + c])))


@njit(**_OPTS)
def layer_norm(x, gamma, beta, eps):  # pragma: no cover
    """``LayerNorm(x)`` of ``x (T, D)``, a new array."""
    out = np.empty_like(x)
    _layer_norm(x, gamma, beta, eps, out)
    return out


@njit(**_OPTS)
def norm_linear(x, gamma, beta, w, b, eps):  # pragma: no cover
    """``LN(x) @ w + b`` for ``x (T, D)``, ``w (D, C)`` → ``(T, C)``, a new array."""
    normed = layer_norm(x, gamma, beta, eps)
    y = np.dot(normed, w)
    _add_bias(y, b, False)
    return y


@njit(**_OPTS)
def add_linear(h, x, w, b):  # pragma: no cover
    """``h += x @ w + b`` in place, ``h (T, C)``, ``x (T, D)``, ``w (D, C)``."""
    _add_residual(h, np.dot(x, w), b)


@njit(**_OPTS)
def mlp_residual(h, gamma, beta, w1, b1, w2, b2, eps):  # pragma: no cover
    """``h += fc2(relu(fc1(LN(h))))`` in place; ``w1 (D, M)``, ``w2 (M, D)``."""
    t, d = h.shape
    normed = np.empty((t, d), dtype=h.dtype)
    _mlp_residual(h, gamma, beta, w1, b1, w2, b2, eps, normed, np.empty((t, w1.shape[1]), dtype=h.dtype), np.empty((t, d), dtype=h.dtype))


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
