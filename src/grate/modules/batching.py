"""Turn padded graph observations into a packed batch of real nodes and real edges.

The env pads every graph to ``N = max_nodes`` rows and ``K`` neighbour slots. The networks
never run on that padding:

* Node-wise layers (projections, MLPs, norms, the ResGated maps) run on a *packed* tensor
  ``(T, D)`` that holds only the ``T`` real nodes of the whole batch, graph after graph.
* Message passing runs over the real edges only (a CSR list sorted by target node).
* Attention needs a rectangular layout; graphs are sorted by node count and split into
  groups of at most ``group_size``, each padded only to its own largest graph, so the padded
  area (and the quadratic attention cost) stays close to ``sum(n_b ** 2)``. That layout is
  one row gather with an index computed here once per batch, not
  :func:`torch_geometric.utils.to_dense_batch` per group and call: on 64 graphs of 100-300
  nodes the gather's forward and backward took a quarter of the time
  (``benchmarks/dense_batch.py``).

:class:`GraphBatch` is computed once per network call from the observation tensors and
carries every index the layers need.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import threading
from collections import OrderedDict

import numpy as np
import torch
from torch import Tensor
from torch_geometric import EdgeIndex
from torch_geometric.utils import to_dense_batch

__all__ = ["GraphBatch", "AttentionGroup", "cached_graph_batch"]


@dataclass
class AttentionGroup:
    """A group of graphs padded to a common node count for attention.

    Attributes:
        graphs: ``(G,)`` indices of the group's graphs in the batch.
        num_nodes: ``n_g``, the largest node count in the group.
        gather_index: ``(G * n_g,)`` packed node index of every padded row (padding rows
            repeat the graph's first node; the key mask hides them).
        key_mask: ``(G, 1, 1, n_g)`` bool, True for real nodes; ``None`` when the group has
            no padding (every graph has ``n_g`` nodes), which lets attention skip the mask.
        first: position of the group's first graph in ``GraphBatch.group_order``.
    """

    graphs: Tensor
    num_nodes: int
    gather_index: Tensor
    key_mask: Tensor | None
    first: int = 0


@dataclass
class GraphBatch:
    """Packed view of a batch of padded graph observations.

    Build it with :meth:`from_padded`. Node tensors in the packed layout are ``(T, D)``:
    graph 0's real nodes first, then graph 1's, and so on.

    Attributes:
        batch_size: ``B``, the number of graphs (leading batch dims flattened).
        num_nodes: ``n = max(node_count)``, the trimmed padded size.
        num_real: ``T``, the number of real nodes in the batch.
        node_offset: ``(B,)`` packed index of each graph's first node.
        node_count: ``(B,)`` real nodes per graph.
        node_graph: ``(T,)`` graph of each packed node.
        node_local: ``(T,)`` row of each packed node inside its graph's padded layout.
        neighbours: ``(T, K)`` packed neighbour index per slot; ``T`` where the slot is not a
            real edge.
        edge_mask: ``(T, K)`` bool, True for real edges.
        src, dst: ``(E,)`` real edges ``src -> dst`` (message from ``src`` aggregated at
            ``dst``), sorted by ``dst``.
        ptr: ``(T + 1,)`` CSR row pointer over ``dst``.
        current: ``(B,)`` packed index of each graph's current node.
        slot_nodes: ``(B, K)`` packed index of the current node's neighbour in each slot (the
            current node itself where the slot is padded).
        action_mask: ``(B, K)`` bool, the selectable slots.
        groups: attention groups (see :class:`AttentionGroup`).
        gather_index: ``(R,)`` concatenation of the groups' gather indices, ``R = sum G n_g``:
            one ``index_select`` builds every group's padded rows at once.
        group_rows: ``len(groups) + 1`` start rows of each group in that concatenation.
        scatter_index: ``(T,)`` row of each packed node in the concatenation of the groups'
            flattened ``(G * n_g)`` padded layouts.
        group_order: ``(B,)`` the graphs in the order the groups list them.
        group_inverse: ``(B,)`` position of each graph in ``group_order``.
    """

    batch_size: int
    num_nodes: int
    num_real: int
    node_offset: Tensor
    node_count: Tensor
    node_graph: Tensor
    node_local: Tensor
    neighbours: Tensor
    edge_mask: Tensor
    src: Tensor
    dst: Tensor
    ptr: Tensor
    current: Tensor
    slot_nodes: Tensor
    action_mask: Tensor
    groups: list[AttentionGroup]
    gather_index: Tensor
    group_rows: list[int]
    scatter_index: Tensor
    group_order: Tensor
    group_inverse: Tensor
    _cache: dict = field(default_factory=dict, repr=False)

    @classmethod
    def from_padded(
        cls,
        neighbours: Tensor,
        edge_mask: Tensor,
        current_node: Tensor,
        node_count: Tensor,
        action_mask: Tensor,
        *,
        group_size: int = 16,
    ) -> GraphBatch:
        """Index a batch of padded observations (leading batch dims already flattened).

        Args:
            neighbours: ``(B, N, K)`` integer neighbour table (own index where padded).
            edge_mask: ``(B, N, K)`` bool, True for real edges.
            current_node: ``(B, 1)`` or ``(B,)`` current node per graph.
            node_count: ``(B, 1)`` or ``(B,)`` real nodes per graph (the first rows).
            action_mask: ``(B, K)`` bool, selectable slots.
            group_size: at most this many graphs share one padded attention layout.

        Returns:
            The :class:`GraphBatch`.
        """
        if neighbours.shape[0] == 1 and neighbours.device.type == "cpu":
            return cls._from_one_graph(neighbours[0], edge_mask[0], current_node, node_count, action_mask)
        return cls._from_batch(neighbours, edge_mask, current_node, node_count, action_mask, group_size=group_size)

    @classmethod
    def _from_batch(
        cls, neighbours: Tensor, edge_mask: Tensor, current_node: Tensor, node_count: Tensor, action_mask: Tensor,
        *, group_size: int,
    ) -> GraphBatch:
        """:meth:`from_padded` for any batch on any device, in torch ops."""
        device = neighbours.device
        b, _, k = neighbours.shape
        # An all-zero observation (a spec's placeholder, an unfilled buffer slot) has
        # node_count 0; it is run as a one-node graph without edges so outputs stay finite.
        count = node_count.reshape(b).long().clamp(1, neighbours.shape[1])
        current = torch.minimum(current_node.reshape(b).long().clamp_min(0), count - 1)
        n = int(count.max())
        nbrs = neighbours[:, :n].long()
        arange_n = torch.arange(n, device=device)
        # A slot is a real edge only if it is marked as one and points at a real node of the
        # same graph (defensive against inconsistent padding); every other slot is
        # normalised to the node's own index.
        emask = (
            edge_mask[:, :n]
            & (nbrs >= 0)
            & (nbrs < count.view(b, 1, 1))
            & (arange_n.view(1, n, 1) < count.view(b, 1, 1))
        )
        nbrs = torch.where(emask, nbrs, arange_n.view(1, n, 1))

        # Packed layout: row (graph g, node i < count[g]) -> offset[g] + i.
        offset = torch.cumsum(count, 0) - count
        t = int(count.sum())
        if b == 1:
            # A single graph (every decision) is its own packed layout: no gathers.
            graph_of = torch.zeros(t, dtype=torch.long, device=device)
            local = arange_n
            packed_rows, valid = nbrs[0], emask[0]
        else:
            graph_of = torch.repeat_interleave(torch.arange(b, device=device), count)
            local = torch.arange(t, device=device) - offset[graph_of]  # (T,)
            valid = emask[graph_of, local]
            packed_rows = nbrs[graph_of, local] + offset[graph_of].unsqueeze(1)  # (T, K)

        # Neighbour table in packed indices.
        table = torch.where(valid, packed_rows, torch.full_like(packed_rows, t))
        src = table[valid]
        deg = valid.sum(1)
        dst = torch.repeat_interleave(torch.arange(t, device=device), deg)
        ptr = torch.zeros(t + 1, dtype=torch.long, device=device)
        ptr[1:] = torch.cumsum(deg, 0)

        # Current node and its slots, in packed indices.
        current_packed = offset + current
        slots = nbrs[torch.arange(b, device=device), current]  # (B, K)
        slot_nodes = slots + offset.unsqueeze(1)

        # Attention groups: graphs sorted by node count (largest first), so each group pads
        # only to its own largest graph.
        order = torch.argsort(count, descending=True, stable=True)
        groups: list[AttentionGroup] = []
        scatter_index = torch.empty(t, dtype=torch.long, device=device)
        row_base = 0
        group_rows = [0]
        counts_sorted = count[order].tolist()
        for start in range(0, b, group_size):
            ids = order[start : start + group_size]
            g = ids.numel()
            ng = int(counts_sorted[start])
            pos = arange_n[:ng]
            g_count = count[ids]
            g_real = pos.unsqueeze(0) < g_count.unsqueeze(1)  # (G, n_g)
            # Padded rows gather the graph's first node: as keys they are masked out, and as
            # queries their outputs are never read back, so any real row will do.
            first = offset[ids].unsqueeze(1)
            gather = (first + torch.where(g_real, pos.unsqueeze(0), 0)).reshape(-1)
            rows_flat = row_base + torch.arange(g, device=device).unsqueeze(1) * ng + pos.unsqueeze(0)
            full = bool(g_real.all())
            if full:  # no padded rows (always so for a single graph): no masked gathers
                scatter_index[gather] = rows_flat.reshape(-1)
            else:
                scatter_index[gather[g_real.reshape(-1)]] = rows_flat[g_real]
            groups.append(
                AttentionGroup(
                    graphs=ids,
                    num_nodes=ng,
                    gather_index=gather,
                    key_mask=None if full else g_real.view(g, 1, 1, ng),
                    first=start,
                )
            )
            row_base += g * ng
            group_rows.append(row_base)
        return cls(
            batch_size=b,
            num_nodes=n,
            num_real=t,
            node_offset=offset,
            node_count=count,
            node_graph=graph_of,
            node_local=local,
            neighbours=table,
            edge_mask=valid,
            src=src,
            dst=dst,
            ptr=ptr,
            current=current_packed,
            slot_nodes=slot_nodes,
            action_mask=action_mask.reshape(b, k).bool(),
            groups=groups,
            gather_index=torch.cat([gr.gather_index for gr in groups]),
            group_rows=group_rows,
            scatter_index=scatter_index,
            group_order=order,
            group_inverse=torch.argsort(order),
        )

    @classmethod
    def _from_one_graph(
        cls, neighbours: Tensor, edge_mask: Tensor, current_node: Tensor, node_count: Tensor, action_mask: Tensor
    ) -> GraphBatch:
        """:meth:`from_padded` for one graph on the CPU (every decision), with the same rules
        and fields, in numpy: a dozen array ops instead of sixty torch ops for indices that
        are trivial for one graph (it is its own packed layout and its only attention group).

        **Shapes:** ``(N, K)``, ``(N, K)``, one current node, one node count, ``(K,)`` or ``(1, K)``.
        """
        nbrs, emask = neighbours.numpy(), edge_mask.numpy().astype(bool, copy=False)
        t = min(max(int(node_count.reshape(-1)[0]), 1), nbrs.shape[0])
        current = min(max(int(current_node.reshape(-1)[0]), 0), t - 1)
        nbrs = nbrs[:t].astype(np.int64)
        rows = np.arange(t)
        valid = emask[:t] & (nbrs >= 0) & (nbrs < t)
        nbrs = np.where(valid, nbrs, rows[:, None])
        table = np.where(valid, nbrs, t)
        degree = valid.sum(1)
        ptr = np.zeros(t + 1, dtype=np.int64)
        np.cumsum(degree, out=ptr[1:])
        nodes = torch.from_numpy(rows)
        zero = torch.zeros(1, dtype=torch.long)
        return cls(
            batch_size=1,
            num_nodes=t,
            num_real=t,
            node_offset=zero,
            node_count=torch.tensor([t]),
            node_graph=torch.zeros(t, dtype=torch.long),
            node_local=nodes,
            neighbours=torch.from_numpy(table),
            edge_mask=torch.from_numpy(valid),
            src=torch.from_numpy(table[valid]),
            dst=torch.from_numpy(np.repeat(rows, degree)),
            ptr=torch.from_numpy(ptr),
            current=torch.tensor([current]),
            slot_nodes=torch.from_numpy(nbrs[current : current + 1]),
            action_mask=action_mask.reshape(1, -1).bool(),
            groups=[AttentionGroup(graphs=zero, num_nodes=t, gather_index=nodes, key_mask=None, first=0)],
            gather_index=nodes,
            group_rows=[0, t],
            scatter_index=nodes,
            group_order=zero,
            group_inverse=zero,
        )

    @property
    def num_edges(self) -> int:
        """Number of real edges ``E``."""
        return int(self.src.numel())

    @property
    def edge_index(self) -> Tensor:
        """``(2, E)`` edge index in PyG's ``(source, target)`` convention."""
        if "edge_index" not in self._cache:
            self._cache["edge_index"] = torch.stack([self.src, self.dst])
        return self._cache["edge_index"]

    @property
    def sorted_edge_index(self) -> EdgeIndex:
        """:attr:`edge_index` as a PyG :class:`~torch_geometric.EdgeIndex` sorted by target,
        which lets a layer's fused ``message_and_aggregate`` run."""
        if "sorted_edge_index" not in self._cache:
            self._cache["sorted_edge_index"] = EdgeIndex(
                self.edge_index, sparse_size=(self.num_real, self.num_real), sort_order="col"
            )
        return self._cache["sorted_edge_index"]

    def transposed_csr(self) -> tuple[Tensor, Tensor]:
        """Edges grouped by source: ``(tptr (T + 1,), tdst (E,))``, computed once.

        ``tdst[tptr[j]:tptr[j + 1]]`` are the targets that receive a message from ``j``; the
        backward pass of message passing uses it to reduce per source node without atomics.
        """
        if "tcsr" not in self._cache:
            order = torch.argsort(self.src, stable=True)
            tptr = torch.zeros(self.num_real + 1, dtype=torch.long, device=self.src.device)
            tptr[1:] = torch.cumsum(torch.bincount(self.src, minlength=self.num_real), 0)
            self._cache["tcsr"] = (tptr, self.dst[order])
        return self._cache["tcsr"]

    def neighbour_keys(self) -> tuple[Tensor, Tensor]:
        """Each node and its distinct neighbours, as attention keys; computed once.

        Returns:
            ``index (T, S)``: row ``i`` lists packed node ``i`` and each of its neighbours
            once, ascending, in its first ``valid[i].sum()`` columns, and ``i`` itself in the
            rest; ``S <= K + 1`` is the largest such set in the batch. ``valid (T, S)`` bool
            marks the listed keys. A neighbour held in two slots, or ``i`` held as its own
            neighbour, is one key, as in an attention masked by the adjacency matrix.
        """
        if "neighbour_keys" not in self._cache:
            t = self.num_real
            own = torch.arange(t, device=self.neighbours.device).unsqueeze(1)
            table = torch.cat([own, torch.where(self.edge_mask, self.neighbours, own)], 1)  # (T, K + 1)
            table = table.sort(1).values
            repeat = torch.zeros_like(table, dtype=torch.bool)
            repeat[:, 1:] = table[:, 1:] == table[:, :-1]
            # Repeats become T, which sorts after every real index, so each row's distinct
            # keys come first and the table can be cut to the longest row.
            table = table.masked_fill(repeat, t).sort(1).values
            count = table.shape[1] - repeat.sum(1, keepdim=True)  # (T, 1)
            s = int(count.max())
            valid = torch.arange(s, device=table.device) < count
            self._cache["neighbour_keys"] = (torch.where(valid, table[:, :s], own), valid)
        return self._cache["neighbour_keys"]

    def pack(self, padded: Tensor) -> Tensor:
        """``(B, N', ...)`` padded node tensor (``N' >= n``) -> ``(T, ...)`` packed."""
        if self.batch_size == 1:  # one graph's real nodes are its first rows: a view
            return padded[0, : self.num_real]
        return padded[self.node_graph, self.node_local]

    def unpack(self, packed: Tensor, fill: float = 0.0) -> Tensor:
        """``(T, ...)`` packed -> ``(B, n, ...)`` padded with ``fill``
        (:func:`torch_geometric.utils.to_dense_batch`)."""
        dense, _ = to_dense_batch(
            packed, self.node_graph, fill_value=fill, max_num_nodes=self.num_nodes, batch_size=self.batch_size
        )
        return dense


# A training step evaluates several networks on the same observation tensors (in a discrete
# SAC update: the actor and both critics on the observation, the actor and the target critics
# on the next one). The index is a pure function of those tensors, so it is built once per
# tensor set. Entries hold references to their key tensors, so a key's ids cannot be reused
# by other tensors while it is cached, and the tensors' version counters catch in-place edits.
_CACHE_SIZE = 4
_cache: OrderedDict[tuple, tuple[tuple[Tensor, ...], GraphBatch]] = OrderedDict()
_cache_lock = threading.Lock()


def cached_graph_batch(
    neighbours: Tensor,
    edge_mask: Tensor,
    current_node: Tensor,
    node_count: Tensor,
    action_mask: Tensor,
    *,
    group_size: int = 16,
) -> GraphBatch:
    """:meth:`GraphBatch.from_padded` on the flattened tensors, memoised per tensor set.

    Takes the observation tensors with their leading batch dims (``(*B, N, K)`` etc.).
    """
    tensors = (neighbours, edge_mask, current_node, node_count, action_mask)
    try:
        key: tuple | None = tuple((id(t), t._version) for t in tensors) + (group_size,)
    except (RuntimeError, AttributeError):  # e.g. tensors without a version counter
        key = None
    if key is not None:
        with _cache_lock:
            hit = _cache.get(key)
            if hit is not None and all(a is b for a, b in zip(hit[0], tensors)):
                _cache.move_to_end(key)
                return hit[1]
    n, k = neighbours.shape[-2:]
    graph = GraphBatch.from_padded(
        neighbours.reshape(-1, n, k),
        edge_mask.reshape(-1, n, k),
        current_node.reshape(-1),
        node_count.reshape(-1),
        action_mask.reshape(-1, k),
        group_size=group_size,
    )
    if key is not None:
        with _cache_lock:
            _cache[key] = (tensors, graph)
            while len(_cache) > _CACHE_SIZE:
                _cache.popitem(last=False)
    return graph

