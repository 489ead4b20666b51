"""Test and benchmark helpers: synthetic observations with the layout of :mod:`grate.keys`.

Not part of the library's API (as ``torch_geometric.testing``): the networks never need it.

The graphs imitate the informative graph of the exploration env: nodes on a square lattice
(``spacing`` px) over a ``width x height`` px map, restricted to a random connected region of
"free space" grown from a seed cell; each node's neighbour slots hold the lattice nodes within
two lattice steps (up to 24), nearest first, and a random symmetric subset of those edges is
removed, as walls and unknown space remove segments in the real graph. Slots beyond a node's
real neighbours are padded with the node's own index and ``edge_mask`` False.

The generator is numpy-only and seeded, so a seed reproduces the same observations.

:class:`MaskedDenseNeighbourAttention` is the reference for the sparse
:class:`~grate.modules.ariadne.NeighbourAttention`: the same layer computed as a dense
``(n, n)`` attention per graph masked by the adjacency matrix, for the equality tests and as
the baseline of ``benchmarks/policy_speed.py --dense-reference``.

:func:`rebuilt_graph` and :func:`canonical_graph` check the incremental informative graph
against one built from scratch (the large-map tests and ``benchmarks/soak.py``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from tensordict import TensorDict

from grate import keys
from grate.envs.observation import ObservationLayout, path_distances
from grate.sim.exploration import Exploration
from grate.sim.graph import InformativeGraph
from grate.modules.ariadne import NeighbourAttention
from grate.modules.batching import GraphBatch
from grate.modules.vmap import gather_rows

__all__ = [
    "synthetic_graph",
    "synthetic_observation",
    "permute_observation",
    "pad_observation",
    "MaskedDenseNeighbourAttention",
    "use_masked_dense_attention",
    "canonical_graph",
    "rebuilt_graph",
]

# Offsets of the 5 x 5 lattice window around a node (without the node itself), nearest
# first; ties broken by angle so the slot order is deterministic.
_OFFSETS = sorted(
    ((dx, dy) for dx in range(-2, 3) for dy in range(-2, 3) if (dx, dy) != (0, 0)),
    key=lambda o: (o[0] ** 2 + o[1] ** 2, float(np.arctan2(o[1], o[0]))),
)


def synthetic_graph(
    rng: np.random.Generator,
    node_count: int,
    num_slots: int = 25,
    *,
    width: int = 640,
    height: int = 480,
    spacing: float = 18.0,
    edge_drop: float = 0.22,
) -> dict[str, np.ndarray]:
    """One unpadded graph: ``node_count`` nodes grown as a connected lattice region.

    Args:
        rng: numpy random generator (the only source of randomness).
        node_count: number of real nodes (at most the lattice size, 35 x 26 by default).
        num_slots: neighbour slots per node ``K``; 24 window neighbours fit in ``K = 25``.
        width, height: map size in pixels.
        spacing: lattice spacing in pixels.
        edge_drop: probability that an undirected lattice edge is blocked.

    Returns:
        A dict of numpy arrays ``node_features (M, F)`` (the env's robot-centred layout,
        :mod:`grate.envs.observation`), ``node_positions (M, 2)`` px, ``neighbours (M, K)``,
        ``edge_mask (M, K)``, ``current_node ()``, ``position (2,)`` with ``M = node_count``.
    """
    cols, rows = int(width // spacing), int(height // spacing)
    if not 1 <= node_count <= cols * rows:
        raise ValueError(f"node_count must lie in [1, {cols * rows}], got {node_count}")
    # Random connected region: grow from a seed cell by adding random frontier cells.
    grid = -np.ones((rows, cols), dtype=np.int64)
    start = (int(rng.integers(rows)), int(rng.integers(cols)))
    cells = [start]
    grid[start] = 0
    frontier = {start}
    while len(cells) < node_count:
        frontier_list = sorted(frontier)
        r, c = frontier_list[int(rng.integers(len(frontier_list)))]
        dr, dc = ((1, 0), (-1, 0), (0, 1), (0, -1))[int(rng.integers(4))]
        rr, cc = r + dr, c + dc
        if 0 <= rr < rows and 0 <= cc < cols and grid[rr, cc] < 0:
            grid[rr, cc] = len(cells)
            cells.append((rr, cc))
            frontier.add((rr, cc))
        # Retire cells with no free 4-neighbour left so the loop always makes progress.
        if all(
            not (0 <= r + a < rows and 0 <= c + b < cols) or grid[r + a, c + b] >= 0
            for a, b in ((1, 0), (-1, 0), (0, 1), (0, -1))
        ):
            frontier.discard((r, c))
    # Shuffle node order: nothing may depend on the growth order.
    order = rng.permutation(node_count)
    rc = np.asarray(cells)[order]
    grid[rc[:, 0], rc[:, 1]] = np.arange(node_count)

    m = node_count
    pair_block = rng.random((m, m)) < edge_drop
    pair_block = np.triu(pair_block, 1)
    pair_block = pair_block | pair_block.T
    neighbours = np.repeat(np.arange(m)[:, None], num_slots, axis=1)
    edge_mask = np.zeros((m, num_slots), dtype=bool)
    fill = np.zeros(m, dtype=np.int64)
    for dx, dy in _OFFSETS:
        r, c = rc[:, 0] + dy, rc[:, 1] + dx
        inside = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
        j = np.full(m, -1)
        j[inside] = grid[r[inside], c[inside]]
        ok = (j >= 0) & (fill < num_slots)
        ok[ok] &= ~pair_block[np.nonzero(ok)[0], j[ok]]
        idx = np.nonzero(ok)[0]
        neighbours[idx, fill[idx]] = j[idx]
        edge_mask[idx, fill[idx]] = True
        fill[idx] += 1

    x = (rc[:, 1] + 0.5) * spacing
    y = (rc[:, 0] + 0.5) * spacing
    utility = np.where(rng.random(m) < 0.3, rng.random(m), 0.0)
    guidepost = (rng.random(m) < 0.2).astype(np.float64)
    candidates = np.nonzero(edge_mask.any(-1))[0]
    if len(candidates) == 0:  # a single node, or every edge blocked: keep one edge
        if m < 2:
            raise ValueError("a graph needs at least two nodes to have an action")
        return synthetic_graph(
            rng, node_count, num_slots, width=width, height=height, spacing=spacing,
            edge_drop=edge_drop,
        )
    current = int(rng.choice(candidates))
    positions = np.stack([x, y], axis=-1)
    layout = ObservationLayout()
    distance = path_distances(positions, neighbours, edge_mask.sum(-1), current) / layout.position_scale
    is_current = np.arange(m) == current
    features = np.stack(
        [
            (x - x[current]) / layout.position_scale,
            (y - y[current]) / layout.position_scale,
            utility,
            guidepost,
            is_current,
            np.minimum(distance, layout.distance_cap),
        ],
        axis=-1,
    ).astype(np.float32)
    position = positions[current].astype(np.float32)
    return {
        "node_features": features,
        "node_positions": positions.astype(np.float32),
        "neighbours": neighbours,
        "edge_mask": edge_mask,
        "current_node": np.int64(current),
        "position": position,
    }


def synthetic_observation(
    batch_size: Sequence[int] | int = (),
    *,
    max_nodes: int = 320,
    num_slots: int = 25,
    node_count: int | tuple[int, int] = (100, 300),
    seed: int = 0,
    edge_drop: float = 0.22,
) -> TensorDict:
    """A batch of padded synthetic observations (the observation keys of :mod:`grate.keys`).

    Args:
        batch_size: leading batch shape, e.g. ``()``, ``(2,)``, ``(3, 2)``.
        max_nodes: padded node dimension ``N``.
        num_slots: neighbour slots ``K``.
        node_count: a fixed real node count, or an inclusive ``(low, high)`` range drawn per
            graph.
        seed: seed of the numpy generator.
        edge_drop: probability that an undirected lattice edge is blocked (0.22 leaves about
            60 % of the slots valid for 100-300 node graphs).

    Returns:
        A :class:`~tensordict.TensorDict` of batch size ``batch_size``.

    **Shapes:** node features ``(*B, N, F)``, node positions ``(*B, N, 2)``, neighbours and edge mask ``(*B, N, K)``, action
    mask ``(*B, K)``, current node and node count ``(*B, 1)``, robot position ``(*B, 2)``.
    """
    batch_size = (batch_size,) if isinstance(batch_size, int) else tuple(batch_size)
    rng = np.random.default_rng(seed)
    total = int(np.prod(batch_size)) if batch_size else 1
    lo, hi = (node_count, node_count) if isinstance(node_count, int) else node_count
    if hi > max_nodes:
        raise ValueError(f"node_count up to {hi} does not fit max_nodes={max_nodes}")
    n, k = max_nodes, num_slots
    feats = np.zeros((total, n, ObservationLayout().num_features), np.float32)
    node_pos = np.zeros((total, n, 2), np.float32)
    nbrs = np.repeat(np.repeat(np.arange(n)[None, :, None], k, axis=2), total, axis=0)
    emask = np.zeros((total, n, k), bool)
    current = np.zeros((total, 1), np.int64)
    counts = np.zeros((total, 1), np.int64)
    pos = np.zeros((total, 2), np.float32)
    for b in range(total):
        m = int(rng.integers(lo, hi + 1))
        g = synthetic_graph(rng, m, k, edge_drop=edge_drop)
        feats[b, :m] = g["node_features"]
        node_pos[b, :m] = g["node_positions"]
        nbrs[b, :m] = g["neighbours"]
        emask[b, :m] = g["edge_mask"]
        current[b, 0] = g["current_node"]
        counts[b, 0] = m
        pos[b] = g["position"]
    node_mask = np.arange(n)[None, :] < counts
    action_mask = emask[np.arange(total), current[:, 0]]
    td = TensorDict(
        {
            keys.NODE_FEATURES: torch.from_numpy(feats),
            keys.NODE_POSITIONS: torch.from_numpy(node_pos),
            keys.NODE_MASK: torch.from_numpy(node_mask),
            keys.NEIGHBOURS: torch.from_numpy(nbrs.astype(np.int16)),
            keys.EDGE_MASK: torch.from_numpy(emask),
            keys.CURRENT_NODE: torch.from_numpy(current),
            keys.NODE_COUNT: torch.from_numpy(counts),
            keys.ROBOT_POSITION: torch.from_numpy(pos),
            keys.ACTION_MASK: torch.from_numpy(action_mask),
        },
        batch_size=[total],
    )
    return td.reshape(batch_size) if batch_size else td[0]


def permute_observation(obs: TensorDict, perm: torch.Tensor) -> TensorDict:
    """Relabel the real nodes of an unbatched observation.

    ``perm[new] = old`` must be a permutation of ``range(node_count)``; padded rows stay in
    place. Neighbour tables are relabelled consistently and slot order is kept, so a model's
    per-slot outputs must not change.
    """
    if obs.batch_dims:
        raise ValueError("permute_observation takes one unbatched observation")
    n = obs[keys.NODE_FEATURES].shape[-2]
    m = int(obs[keys.NODE_COUNT])
    full = torch.cat([perm.long(), torch.arange(m, n)])
    inverse = torch.empty_like(full)
    inverse[full] = torch.arange(n)
    out = obs.clone()
    out[keys.NODE_FEATURES] = obs[keys.NODE_FEATURES][full]
    out[keys.NODE_POSITIONS] = obs[keys.NODE_POSITIONS][full]
    out[keys.NODE_MASK] = obs[keys.NODE_MASK][full]
    out[keys.EDGE_MASK] = obs[keys.EDGE_MASK][full]
    out[keys.NEIGHBOURS] = inverse[obs[keys.NEIGHBOURS][full].long()].to(torch.int16)
    out[keys.CURRENT_NODE] = inverse[obs[keys.CURRENT_NODE]]
    return out


def pad_observation(obs: TensorDict, max_nodes: int) -> TensorDict:
    """Re-pad an unbatched observation to ``max_nodes`` (larger than its ``N``)."""
    n = obs[keys.NODE_FEATURES].shape[-2]
    if max_nodes < n:
        raise ValueError(f"max_nodes={max_nodes} is smaller than the current N={n}")
    extra = max_nodes - n
    k = obs[keys.NEIGHBOURS].shape[-1]
    out = obs.clone()
    out[keys.NODE_FEATURES] = torch.cat(
        [obs[keys.NODE_FEATURES], torch.zeros(extra, obs[keys.NODE_FEATURES].shape[-1])]
    )
    out[keys.NODE_POSITIONS] = torch.cat([obs[keys.NODE_POSITIONS], torch.zeros(extra, 2)])
    out[keys.NODE_MASK] = torch.cat([obs[keys.NODE_MASK], torch.zeros(extra, dtype=torch.bool)])
    pad_nbrs = torch.arange(n, max_nodes).unsqueeze(-1).expand(extra, k).to(torch.int16)
    out[keys.NEIGHBOURS] = torch.cat([obs[keys.NEIGHBOURS], pad_nbrs])
    out[keys.EDGE_MASK] = torch.cat([obs[keys.EDGE_MASK], torch.zeros(extra, k, dtype=torch.bool)])
    return out


class MaskedDenseNeighbourAttention(NeighbourAttention):
    r""":class:`~grate.modules.ariadne.NeighbourAttention` computed densely: per attention group
    of the :class:`~grate.modules.batching.GraphBatch`, the full ``(G, H, n_g, n_g)`` scores with
    a boolean mask that admits ``j`` for query ``i`` iff ``j = i`` or ``j`` is a neighbour of
    ``i``. Same parameters, same result; ``O(n^2)`` instead of ``O(n K)``.

    **Shapes:** ``(T, D)`` packed node features -> ``(T, D)``.
    """

    def forward(self, x: torch.Tensor, graph: GraphBatch) -> torch.Tensor:
        d, h = self.embed_dim, self.num_heads
        rows = gather_rows(self.qkv(x), graph.gather_index)  # (R, 3D): every group's padded rows
        # Edge src -> dst: dst attends to src; both lie in the same group.
        row_dst, row_src = graph.scatter_index[graph.dst], graph.scatter_index[graph.src]
        outs = []
        for gi, group in enumerate(graph.groups):
            g, n = group.graphs.numel(), group.num_nodes
            base, end = graph.group_rows[gi], graph.group_rows[gi + 1]
            z = rows[base:end].view(g, n, 3, h, d // h)
            q, k, v = z.permute(2, 0, 3, 1, 4).unbind(0)  # each (G, H, n, D/H)
            mask = torch.zeros(g, n, n, dtype=torch.bool, device=x.device)
            mask.diagonal(dim1=1, dim2=2).fill_(True)  # padded query rows keep one key
            inside = (row_dst >= base) & (row_dst < end)
            local = row_dst[inside] - base
            mask[local // n, local % n, (row_src[inside] - base) % n] = True
            o = F.scaled_dot_product_attention(q, k, v, attn_mask=mask.unsqueeze(1))  # (G, H, n, D/H)
            outs.append(o.transpose(1, 2).reshape(g * n, d))
        o = torch.cat(outs) if len(outs) > 1 else outs[0]
        return self.out(gather_rows(o, graph.scatter_index))


def use_masked_dense_attention(module: torch.nn.Module) -> torch.nn.Module:
    """Replace every :class:`~grate.modules.ariadne.NeighbourAttention` inside ``module`` by a
    :class:`MaskedDenseNeighbourAttention` holding the same parameters (in place; returns
    ``module``)."""
    for parent in list(module.modules()):
        for name, child in list(parent.named_children()):
            if isinstance(child, NeighbourAttention) and not isinstance(child, MaskedDenseNeighbourAttention):
                dense = MaskedDenseNeighbourAttention(child.embed_dim, child.num_heads, backend=child.backend)
                dense.load_state_dict(child.state_dict())
                setattr(parent, name, dense.to(child.qkv.weight.device))
    return module


def canonical_graph(graph: InformativeGraph) -> tuple[dict, set]:
    """Node utilities keyed by pixel, and edges as pixel pairs: comparable across node orders."""
    pos = [tuple(p) for p in graph.positions.tolist()]
    utilities = {p: (int(u), bool(v)) for p, u, v in zip(pos, graph.utility, graph.visited)}
    edges = {tuple(sorted((pos[i], pos[j]))) for i, j in graph.edges().tolist()}
    return utilities, edges


def rebuilt_graph(episode: Exploration) -> InformativeGraph:
    """A graph rebuilt from scratch on the episode's current belief and visits."""
    h, w = episode.belief.shape
    fresh = InformativeGraph(episode.belief.shape, episode.map.start, episode.config.graph)
    fresh.update(episode.belief, episode.frontier_mask, (0, 0, w - 1, h - 1))
    index = {tuple(p): i for i, p in enumerate(fresh.positions.tolist())}
    for p in episode.graph.positions[episode.graph.visited].tolist():
        fresh.mark_visited(index[tuple(p)])
    return fresh
