"""One ResGated layer, forward + backward, on each backend: the fused numba kernel
(``message_and_aggregate``), PyG's per-edge message path, and ``ResGatedGraphConv`` itself.

64 synthetic graphs of 100-300 nodes (about 13 k nodes, 200 k edges), D = 32 and 128.
Prints JSON, milliseconds per call::

    python benchmarks/resgated_speed.py [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from grate import keys
from grate.modules import GraphBatch, ResGatedConv
from grate.testing import synthetic_observation


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    td = synthetic_observation((64,), max_nodes=320, node_count=(100, 300), seed=0)
    graph = GraphBatch.from_padded(
        td[keys.NEIGHBOURS], td[keys.EDGE_MASK], td[keys.CURRENT_NODE], td[keys.NODE_COUNT], td[keys.ACTION_MASK]
    )
    result: dict = {"nodes": graph.num_real, "edges": graph.num_edges, "threads": args.threads}
    for dim in (32, 128):
        x = torch.randn(graph.num_real, dim, requires_grad=True)
        for backend in ("numba", "torch", "pyg"):
            conv = ResGatedConv(dim, backend=backend)
            for _ in range(2):  # warm-up: kernel compilation or cache loading
                conv(x, graph).sum().backward()
            start = time.perf_counter()
            for _ in range(args.repeats):
                conv(x, graph).sum().backward()
            result[f"d{dim}_{backend}_ms"] = round((time.perf_counter() - start) / args.repeats * 1e3, 1)
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
