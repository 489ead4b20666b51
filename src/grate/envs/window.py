"""Bounded views of large graphs: full density near the robot, a rarefied graph beyond.

A 640 × 480 map's graph has 113–305 nodes; a 200 × 200 m site's has about 10 000, and a
policy that attends over every node costs more than linearly in that. Following the
large-scale exploration planners that keep their input bounded (a local window at full
density plus a sparser global graph, Cao et al. 2024), :func:`bounded_view` shows at most
``max_nodes`` rows:

* **Window**: the ``window_share · max_nodes`` nodes nearest the robot along the graph
  (the current node and all its neighbours always among them), exactly as they are, with
  their edges among themselves. The current node's slots keep their order, so an action
  means the same move as on the whole graph.
* **Rest**: the other nodes grouped by the square cells of a grid anchored at the start, of
  a size chosen so that the groups fit in the remaining rows; a group is the connected part of a
  cell (a wall through a cell does not make its two sides one row). Each group becomes one
  row standing at its member nearest the robot along the graph (so its path distance is the
  real cost of reaching it), with the largest utility among its members (what the robot will
  find there: a sum would make a far group outshine every node it holds, a lure that
  vanishes on arrival), marked visited only when all its members are. Two rows are joined
  where any of their members are (at most ``K`` per rarefied row, the nearest kept).

Graphs that fit in ``max_nodes`` are never rarefied, so every map that fits the padding
sees the observation it always did.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

__all__ = ["GraphView", "bounded_view"]

CELL_GROWTH = 1.25
"""Least factor by which the rarefying cell grows while its groups do not fit in the rows left."""


@dataclass(frozen=True)
class GraphView:
    """A graph as the observation shows it: ``m`` rows, row ``i`` standing for graph node
    ``nodes[i]`` (for a rarefied cell, its member nearest the robot).

    **Shapes:** ``nodes (m,)`` int64, ``positions (m, 2)`` px, ``neighbours (m, K)`` int64 row
    indices (slots ``>= degree`` point at the row itself), ``degree (m,)``, ``utility (m,)``
    float64, ``visited (m,)`` bool, ``distance (m,)`` px along the graph from the robot;
    ``current`` is the robot's row, ``window`` the number of full-density rows (the first
    ones) and ``row_of (n,)`` the row each graph node is shown in.
    """

    nodes: np.ndarray
    positions: np.ndarray
    neighbours: np.ndarray
    degree: np.ndarray
    utility: np.ndarray
    visited: np.ndarray
    distance: np.ndarray
    current: int
    window: int
    row_of: np.ndarray


@numba.njit(cache=True, nogil=True)
def _window_rows(neighbours, degree, window, row_of, out, out_degree):
    """Slots of the window rows: each graph slot mapped to the row of its node, in slot
    order, without repeats (several slots can lead into one rarefied cell)."""
    for a in range(window.shape[0]):
        g = window[a]
        d = 0
        for s in range(degree[g]):
            b = row_of[neighbours[g, s]]
            if b == a:
                continue
            repeat = False
            for t in range(d):
                if out[a, t] == b:
                    repeat = True
                    break
            if not repeat:
                out[a, d] = b
                d += 1
        out_degree[a] = d


@numba.njit(cache=True, nogil=True)
def _root(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@numba.njit(cache=True, nogil=True)
def _connected_parts(cell_x, cell_y, member, other, out, first):
    """Label the connected parts of the cells: nodes ``(m,)`` in cells ``(cell_x, cell_y)``,
    edges ``member[e] — other[e]``; joins only nodes of one cell. Labels go out in ``out``
    ``(m,)`` numbered by first appearance (node order), each part's first node in ``first``
    ``(m,)``; returns their count."""
    m = cell_x.shape[0]
    parent = np.arange(m)
    for e in range(member.shape[0]):
        a = member[e]
        b = other[e]
        if cell_x[a] == cell_x[b] and cell_y[a] == cell_y[b]:
            ra = _root(parent, a)
            rb = _root(parent, b)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    label = np.full(m, -1, dtype=np.int64)
    count = 0
    for i in range(m):
        r = _root(parent, i)
        if label[r] < 0:
            label[r] = count
            first[count] = i
            count += 1
        out[i] = label[r]
    return count


@numba.njit(cache=True, nogil=True)
def _rarefied_rows(src, dst, row_positions, size, out, out_degree):
    """Slots of the rarefied rows (``>= size``) from the edges ``src[e] -> dst[e]`` between
    rows: every distinct other row a member reaches, the ``K`` nearest (ties: lower row)."""
    rows, k = out.shape
    counts = np.zeros(rows - size + 1, dtype=np.int64)
    for e in range(src.shape[0]):
        if src[e] != dst[e]:
            counts[src[e] - size + 1] += 1
    starts = np.cumsum(counts)
    targets = np.empty(starts[-1], dtype=np.int64)
    fill = starts[:-1].copy()
    for e in range(src.shape[0]):
        if src[e] != dst[e]:
            targets[fill[src[e] - size]] = dst[e]
            fill[src[e] - size] += 1
    for r in range(size, rows):
        distinct = np.unique(targets[starts[r - size] : starts[r - size + 1]])  # sorted
        length = np.empty(distinct.shape[0])
        for i in range(distinct.shape[0]):
            dx = row_positions[distinct[i], 0] - row_positions[r, 0]
            dy = row_positions[distinct[i], 1] - row_positions[r, 1]
            length[i] = np.sqrt(dx * dx + dy * dy)
        nearest = np.argsort(length, kind="mergesort")  # stable: equal lengths keep row order
        d = min(k, distinct.shape[0])
        for i in range(d):
            out[r, i] = distinct[nearest[i]]
        out_degree[r] = d


def bounded_view(
    positions: np.ndarray,
    neighbours: np.ndarray,
    degree: np.ndarray,
    utility: np.ndarray,
    visited: np.ndarray,
    distance: np.ndarray,
    current: int,
    *,
    max_nodes: int,
    window_share: float,
    cell: float,
) -> GraphView:
    """The bounded view of a graph of ``n > max_nodes`` nodes (see the module docstring).

    Args:
        positions, neighbours, degree, utility, visited: the graph's ``(n, ...)`` arrays
            (:class:`~grate.sim.graph.InformativeGraph`).
        distance: ``(n,)`` path length in px from the robot's node (``inf``: unreachable).
        current: the robot's node.
        max_nodes: rows of the view.
        window_share: share of ``max_nodes`` shown at full density.
        cell: smallest side in px of the rarefying cells (the sides are
            ``cell · CELL_GROWTH**j``, the smallest rung tried at which the groups fit).
    """
    n, k = neighbours.shape
    index = np.arange(n)
    degree = np.asarray(degree, dtype=np.int64)
    must = np.concatenate([[current], neighbours[current, : degree[current]]]).astype(np.int64)
    size = min(n, max(must.size, int(window_share * max_nodes)))
    if size >= max_nodes:
        raise ValueError(f"the window ({size} nodes) leaves no row of max_nodes={max_nodes} for the rest of the graph")
    key = np.asarray(distance, dtype=np.float64).copy()
    key[must] = -1.0  # the robot's node and its neighbours first, whatever their path length
    order = np.lexsort((index, key))
    window = np.sort(order[:size])
    outside = order[size:]  # by path distance, then node index
    budget = max_nodes - size
    # Every edge out of an outside node, and those among outside nodes as places in ``outside``
    # (each once).
    edge_from = np.repeat(outside, degree[outside])
    slot = np.arange(edge_from.size) - np.repeat(np.cumsum(degree[outside]) - degree[outside], degree[outside])
    edge_to = neighbours[edge_from, slot]
    place = np.full(n, -1, dtype=np.int64)
    place[outside] = np.arange(outside.size)
    among = place[edge_to] > place[edge_from]
    member, other = place[edge_from[among]], place[edge_to[among]]
    # A grid anchored at node 0, the start: fixed in the world, so the groups do not shift as
    # the robot moves, and the same in any frame (a robot's map may shift its origin). Cell
    # sides come from a fixed ladder, ``cell · CELL_GROWTH**j``, so they change only when the
    # graph outgrows one, starting near the side at which about ``budget`` cells are full.
    offset = positions[outside] - positions[0]
    member_cell = np.empty(outside.size, dtype=np.int64)
    first = np.empty(outside.size, dtype=np.int64)
    rung = int(np.floor(np.log(max(1.0, 0.4 * np.sqrt(outside.size / budget))) / np.log(CELL_GROWTH)))
    while True:
        side = float(cell) * CELL_GROWTH**rung
        cells = np.floor(offset / side).astype(np.int64)
        groups = _connected_parts(cells[:, 0], cells[:, 1], member, other, member_cell, first)
        if groups <= budget:
            break
        # Groups shrink about with the cells' area.
        rung += max(1, int(np.ceil(np.log(np.sqrt(groups / budget)) / np.log(CELL_GROWTH))))
    # ``outside`` is sorted by path distance, so a group's first member is its nearest.
    representatives = outside[first[:groups]]
    rows = size + groups
    row_of = np.empty(n, dtype=np.int64)
    row_of[window] = np.arange(size)
    row_of[outside] = size + member_cell

    table = np.repeat(np.arange(rows)[:, None], k, axis=1)
    out_degree = np.zeros(rows, dtype=np.int64)
    _window_rows(neighbours, degree, window, row_of, table, out_degree)
    row_positions = np.concatenate([positions[window], positions[representatives]])
    _rarefied_rows(row_of[edge_from], row_of[edge_to], row_positions.astype(np.float64), size, table, out_degree)

    cell_utility = np.zeros(rows - size, dtype=np.float64)
    np.maximum.at(cell_utility, member_cell, utility[outside])
    return GraphView(
        nodes=np.concatenate([window, representatives]),
        positions=row_positions,
        neighbours=table,
        degree=out_degree,
        utility=np.concatenate([utility[window], cell_utility]),
        visited=np.concatenate([visited[window], np.bincount(member_cell, weights=~visited[outside],
                                                             minlength=rows - size) == 0]),
        distance=np.concatenate([distance[window], distance[representatives]]),
        current=int(row_of[current]),
        window=size,
        row_of=row_of,
    )
