"""The collision-free informative graph, updated incrementally.

Nodes are the pixels of a uniform lattice (spacing ``node_spacing``, offset half a
spacing) that the belief knows to be free, plus the robot's start pixel (node 0). Nodes keep
their index for the whole episode: new nodes are appended in row-major lattice order at the
step that reveals them.

Edges: node ``i`` and ``j`` are joined when each is among the other's ``k`` nearest nodes
(mutual k-nearest neighbours, distance ties broken by pixel position) and the straight segment between
them crosses only known-free cells. Mutual neighbourhoods make the adjacency symmetric and
bound every degree by ``k``, so the neighbour table has exactly ``k`` slots.

Utility: the number of frontier cells within ``utility_range`` pixels of a node with a clear
line of sight (the same segment test as edges); utilities below ``min_utility`` are zeroed,
and so is the utility of a visited node: the robot has already scanned from there and the
sensor is deterministic, so another scan from the same node reveals nothing (frontiers it
still sees lie in a wall's shadow from that node).

The incremental update is exact: it gives the same graph as a rebuild from scratch on the
same belief. It rests on two facts: a belief pixel changes at most once (unknown → known), so
a segment judged clear or blocked by an occupied cell keeps its verdict and only segments
blocked by an unknown cell that cross the newly sensed box are checked again; and a node's
utility only depends on pixels within ``utility_range`` (plus the frontier pooling margin)
of it, so only nodes that close to the sensed box are re-evaluated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from grate.sim.belief import first_blocking_code

# Segment verdicts cached per node pair.
_UNCHECKED = np.int8(-1)
_BLOCKED_UNKNOWN = np.int8(0)
_CLEAR = np.int8(1)
_BLOCKED_OCCUPIED = np.int8(2)


@dataclass(frozen=True)
class GraphConfig:
    """Informative graph settings.

    Args:
        node_spacing: lattice spacing in pixels (18 gives 113–304 nodes, median 208, on the
            fully explored benchmark test maps, up to 358 on the training maps; the reference
            had 180–220).
        k: neighbour slots per node (the action space).
        utility_range: frontiers farther than this (pixels) do not count towards utility.
        min_utility: utilities below this are zeroed, so planners do not chase the last few
            frontier cells at the edge of a scan (the reference zeroed ≤ 2 in one version and
            < 5 in the other).
        frontier_cell: frontier pooling block size in pixels.
    """

    node_spacing: int = 18
    k: int = 25
    utility_range: float = 70.0
    min_utility: int = 3
    frontier_cell: int = 4

    def __post_init__(self) -> None:
        for name in ("node_spacing", "k", "frontier_cell"):
            if getattr(self, name) < 1:
                raise ValueError(f"GraphConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.utility_range <= 0:
            raise ValueError(f"GraphConfig.utility_range must be > 0, got {self.utility_range}")


@numba.njit(cache=True, nogil=True)
def _insert_neighbour(knn, knn_keys, i, j, key):
    """Insert node ``j`` with sort ``key`` into node ``i``'s sorted k-nearest row if it fits."""
    k = knn.shape[1]
    if key >= knn_keys[i, k - 1]:
        return
    pos = k - 1
    while pos > 0 and knn_keys[i, pos - 1] > key:
        knn_keys[i, pos] = knn_keys[i, pos - 1]
        knn[i, pos] = knn[i, pos - 1]
        pos -= 1
    knn_keys[i, pos] = key
    knn[i, pos] = j


@numba.njit(cache=True, nogil=True)
def _extend_k_nearest(positions, first_new, n, knn, knn_keys, width, span):
    """Bring each node's k nearest other nodes up to date after nodes ``first_new..n-1``
    were added.

    Rows of ``knn`` ``(capacity, k)`` hold neighbour indices (-1 where fewer than k exist)
    sorted by ``knn_keys``: squared distance, ties broken by the neighbour's row-major pixel,
    so the result depends on the node set only, never on the order nodes were added in.
    Adding nodes can only push farther neighbours out, so old rows only need the new nodes
    offered to them: the update equals a full recomputation.
    """
    for i in range(n):
        xi = positions[i, 0]
        yi = positions[i, 1]
        # Old nodes only meet the new ones; new nodes meet everybody.
        j0 = first_new if i < first_new else 0
        for j in range(j0, n):
            if j == i:
                continue
            dx = np.int64(positions[j, 0] - xi)
            dy = np.int64(positions[j, 1] - yi)
            pixel = np.int64(positions[j, 1]) * width + positions[j, 0]
            _insert_neighbour(knn, knn_keys, i, j, (dx * dx + dy * dy) * span + pixel)


@numba.njit(cache=True, nogil=True)
def _update_edges(belief, positions, n, knn, verdict, box, neighbours, degree):
    """Refresh the pair verdicts needed by the mutual kNN pairs and rebuild the neighbour
    table ``(n, k)`` in place (slots ordered by distance; unused slots hold the node's own
    index)."""
    k = knn.shape[1]
    is_knn = np.zeros((n, n), dtype=np.bool_)
    for i in range(n):
        for s in range(k):
            j = knn[i, s]
            if j >= 0:
                is_knn[i, j] = True
    bx0, by0, bx1, by1 = box[0], box[1], box[2], box[3]
    for i in range(n):
        d = 0
        for s in range(k):
            j = knn[i, s]
            if j < 0 or not is_knn[j, i]:
                continue
            v = verdict[i, j]
            stale = v == -1
            if v == 0:
                # Blocked by unknown: look again if the segment's box meets the sensed box.
                sx0 = min(positions[i, 0], positions[j, 0])
                sx1 = max(positions[i, 0], positions[j, 0])
                sy0 = min(positions[i, 1], positions[j, 1])
                sy1 = max(positions[i, 1], positions[j, 1])
                stale = sx0 <= bx1 and bx0 <= sx1 and sy0 <= by1 and by0 <= sy1
            if stale:
                v = first_blocking_code(belief, positions[i, 0], positions[i, 1], positions[j, 0], positions[j, 1])
                verdict[i, j] = v
                verdict[j, i] = v
            if v == 1:
                neighbours[i, d] = j
                d += 1
        degree[i] = d
        for s in range(d, k):
            neighbours[i, s] = i


@numba.njit(cache=True, nogil=True)
def _update_utilities(belief, positions, n, frontiers, dirty, visited, utility_range, min_utility, utility):
    r2 = utility_range * utility_range
    for i in range(n):
        if not dirty[i]:
            continue
        if visited[i]:
            utility[i] = 0
            continue
        x = positions[i, 0]
        y = positions[i, 1]
        count = 0
        for f in range(frontiers.shape[0]):
            dx = frontiers[f, 0] - x
            dy = frontiers[f, 1] - y
            if dx * dx + dy * dy > r2:
                continue
            if first_blocking_code(belief, x, y, frontiers[f, 0], frontiers[f, 1]) == 1:
                count += 1
        utility[i] = count if count >= min_utility else 0


class InformativeGraph:
    """Incrementally maintained informative graph over a belief grid.

    Args:
        shape: map shape ``(H, W)``.
        start: robot start pixel ``(x, y)``; it is always node 0.
        config: graph settings.

    Attributes (views over the first :attr:`num_nodes` nodes):
        positions: ``(N, 2)`` int32 node pixels ``(x, y)``.
        neighbours: ``(N, K)`` int32 neighbour node indices; slots past :attr:`degree` hold
            the node's own index.
        degree: ``(N,)`` int32 number of real neighbour slots.
        utility: ``(N,)`` int32 observable frontier count.
        visited: ``(N,)`` bool guidepost (the robot has stood on the node).
    """

    def __init__(self, shape: tuple[int, int], start: tuple[int, int], config: GraphConfig = GraphConfig()):
        self.config = config
        self.shape = (int(shape[0]), int(shape[1]))
        h, w = self.shape
        s = config.node_spacing
        self._lattice_x = np.arange(s // 2, w, s, dtype=np.int32)
        self._lattice_y = np.arange(s // 2, h, s, dtype=np.int32)
        # Lattice points become nodes once; -1 marks "not yet a node".
        self._lattice_node = np.full((len(self._lattice_y), len(self._lattice_x)), -1, dtype=np.int32)
        capacity = self._lattice_node.size + 1
        k = config.k
        self._positions = np.zeros((capacity, 2), dtype=np.int32)
        self._neighbours = np.zeros((capacity, k), dtype=np.int32)
        self._degree = np.zeros(capacity, dtype=np.int32)
        self._utility = np.zeros(capacity, dtype=np.int32)
        self._visited = np.zeros(capacity, dtype=bool)
        self._verdict = np.full((capacity, capacity), _UNCHECKED, dtype=np.int8)
        self._knn = np.full((capacity, k), -1, dtype=np.int32)
        self._knn_keys = np.full((capacity, k), np.iinfo(np.int64).max, dtype=np.int64)
        self._knn_nodes = 0  # nodes already offered to the k-nearest rows
        self._n = 1
        self._positions[0] = start
        sx, sy = start
        if (sx - s // 2) % s == 0 and (sy - s // 2) % s == 0:
            self._lattice_node[(sy - s // 2) // s, (sx - s // 2) // s] = 0

    @property
    def num_nodes(self) -> int:
        return self._n

    @property
    def positions(self) -> np.ndarray:
        return self._positions[: self._n]

    @property
    def neighbours(self) -> np.ndarray:
        return self._neighbours[: self._n]

    @property
    def degree(self) -> np.ndarray:
        return self._degree[: self._n]

    @property
    def utility(self) -> np.ndarray:
        return self._utility[: self._n]

    @property
    def visited(self) -> np.ndarray:
        return self._visited[: self._n]

    def mark_visited(self, node: int) -> None:
        """Set the guidepost of ``node``; a visited node's utility is zero from then on."""
        self._visited[node] = True
        self._utility[node] = 0

    def update(self, belief: np.ndarray, frontiers: np.ndarray, box: tuple[int, int, int, int]) -> None:
        """Bring the graph up to date after the belief changed inside ``box``.

        Args:
            belief: ``(H, W)`` uint8 belief.
            frontiers: ``(F, 2)`` int32 frontier pixels of that belief.
            box: inclusive pixel box ``(x_min, y_min, x_max, y_max)`` holding every pixel that
                changed since the last update (``x_min > x_max`` when none did).
        """
        x0, y0, x1, y1 = box
        if x0 <= x1:
            self._add_nodes(belief, box)
        n = self._n
        box_arr = np.array(box, dtype=np.int64)
        if self._knn_nodes < n:
            h, w = self.shape
            _extend_k_nearest(self._positions, self._knn_nodes, n, self._knn, self._knn_keys, w, h * w)
            self._knn_nodes = n
        knn = self._knn[:n]
        _update_edges(belief, self._positions, n, knn, self._verdict, box_arr, self._neighbours, self._degree)
        # Nodes whose utility may have changed: within range of the sensed box grown by the
        # frontier pooling margin (a pooled cell's frontier state depends on its neighbours).
        margin = 2 * self.config.frontier_cell
        px = self._positions[:n, 0]
        py = self._positions[:n, 1]
        gap_x = np.maximum(np.maximum(x0 - margin - px, px - x1 - margin), 0)
        gap_y = np.maximum(np.maximum(y0 - margin - py, py - y1 - margin), 0)
        r = self.config.utility_range
        dirty = (gap_x.astype(np.float64) ** 2 + gap_y.astype(np.float64) ** 2) <= r * r
        if x0 > x1:
            dirty[:] = False
        if dirty.any():
            _update_utilities(
                belief,
                self._positions,
                n,
                frontiers,
                dirty,
                self._visited,
                float(r),
                self.config.min_utility,
                self._utility,
            )

    def _add_nodes(self, belief: np.ndarray, box: tuple[int, int, int, int]) -> None:
        x0, y0, x1, y1 = box
        lx, ly = self._lattice_x, self._lattice_y
        cols = np.nonzero((lx >= x0) & (lx <= x1))[0]
        rows = np.nonzero((ly >= y0) & (ly <= y1))[0]
        if len(cols) == 0 or len(rows) == 0:
            return
        sub = self._lattice_node[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]
        known_free = belief[np.ix_(ly[rows], lx[cols])] == 1
        new_r, new_c = np.nonzero(known_free & (sub < 0))
        count = len(new_r)
        if count == 0:
            return
        idx = np.arange(self._n, self._n + count, dtype=np.int32)
        sub[new_r, new_c] = idx
        self._positions[idx, 0] = lx[cols[new_c]]
        self._positions[idx, 1] = ly[rows[new_r]]
        self._n += count

    def edges(self) -> np.ndarray:
        """Undirected edges ``(E, 2)`` int64 with ``i < j``, sorted."""
        n = self._n
        k = self.config.k
        src = np.repeat(np.arange(n), k)
        dst = self._neighbours[:n].reshape(-1)
        real = (np.arange(k)[None, :] < self._degree[:n, None]).reshape(-1)
        pairs = np.stack([src[real], dst[real]], axis=1)
        pairs = pairs[pairs[:, 0] < pairs[:, 1]]
        return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))].astype(np.int64)
