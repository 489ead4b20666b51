"""Padded attention layout: GraphBatch's precomputed row gather vs torch_geometric.utils.to_dense_batch.

Times the forward and backward pass of moving packed node rows ``(T, C)`` into the attention
groups' padded layout and back (64 synthetic graphs of 100-300 nodes, 96 channels: the
``qkv`` rows of ``grate_cpu``), and of unpacking a packed tensor to ``(B, n, D)``. Prints
JSON, milliseconds per call::

    python benchmarks/dense_batch.py [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from torch_geometric.utils import to_dense_batch

from grate import keys
from grate.modules import GraphBatch
from grate.modules.vmap import gather_rows
from grate.testing import synthetic_observation


def _time_ms(fn, repeats: int) -> float:
    for _ in range(3):
        fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats * 1e3


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    td = synthetic_observation((64,), max_nodes=320, node_count=(100, 300), seed=0)
    graph = GraphBatch.from_padded(
        td[keys.NEIGHBOURS], td[keys.EDGE_MASK], td[keys.CURRENT_NODE], td[keys.NODE_COUNT], td[keys.ACTION_MASK]
    )
    x = torch.randn(graph.num_real, 96, requires_grad=True)
    # What to_dense_batch needs per attention group: the group's packed rows and their graph.
    group_rows = [
        torch.cat([torch.arange(int(graph.node_offset[i]), int(graph.node_offset[i] + graph.node_count[i]))
                   for i in group.graphs.tolist()])
        for group in graph.groups
    ]
    group_batch = [torch.repeat_interleave(torch.arange(g.graphs.numel()), graph.node_count[g.graphs]) for g in graph.groups]
    order = torch.cat(group_rows)

    def precomputed_gather() -> None:
        rows = gather_rows(x, graph.gather_index)  # every group's padded rows at once
        gather_rows(rows * 2.0, graph.scatter_index).sum().backward()

    def dense_batch() -> None:
        outs = []
        for rows, batch, group in zip(group_rows, group_batch, graph.groups):
            dense, mask = to_dense_batch(x[rows], batch, max_num_nodes=group.num_nodes, batch_size=group.graphs.numel())
            outs.append((dense * 2.0)[mask])
        torch.empty_like(x).index_copy(0, order, torch.cat(outs)).sum().backward()

    y = torch.randn(graph.num_real, 32)

    def unpack_index_put() -> None:
        out = y.new_zeros((graph.batch_size, graph.num_nodes, 32))
        out[graph.node_graph, graph.node_local] = y

    def unpack_dense_batch() -> None:
        to_dense_batch(y, graph.node_graph, max_num_nodes=graph.num_nodes, batch_size=graph.batch_size)

    result = {
        "nodes": graph.num_real,
        "groups": len(graph.groups),
        "threads": args.threads,
        "attention_layout_fwd_bwd_ms": {
            "precomputed_gather": round(_time_ms(precomputed_gather, 30), 2),
            "to_dense_batch": round(_time_ms(dense_batch, 30), 2),
        },
        "unpack_ms": {
            "index_put": round(_time_ms(unpack_index_put, 200), 3),
            "to_dense_batch": round(_time_ms(unpack_dense_batch, 200), 3),
        },
    }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
