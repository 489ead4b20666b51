"""The padded, fixed-size graph observation shared by the TorchRL and Gymnasium envs.

Node features are robot-centred and independent of the map's size, so one policy serves
maps of any extent: a node's row of ``NODE_FEATURES`` is

=====  ==================  =====================================================
col    name                value
=====  ==================  =====================================================
0, 1   ``dx``, ``dy``      ``(p - p_robot) / position_scale``  (px → units of 100 px)
2      ``utility``         ``min(utility / utility_scale, 1)``
3      ``visited``         1 once the robot has stood on the node (the guidepost)
4      ``current``         1 on the node the robot stands on
5      ``path_distance``   shortest-path length from the robot along graph edges,
                           ``/ position_scale``, capped at ``distance_cap``
                           (also for nodes the robot cannot reach)
=====  ==================  =====================================================

With ``context`` on (layout 3), four columns describe the belief around each node, read
from the frontier detector's pooled grid (:class:`~grate.sim.frontiers.FrontierGrid`) in
squares of half-size ``context_near`` / ``context_far`` pixels centred on the node; they
say what the utility alone does not: whether a frontier opens onto a large unknown region
or onto a pocket already closed by walls. The 8 symmetries of the square leave them
unchanged, like every column but ``dx`` and ``dy``:

=====  ==================  =====================================================
6      ``unknown_near``    fraction of pooled cells still unknown, near square
7      ``unknown_far``     the same in the far square
8      ``occupied_near``   fraction of pooled cells holding an obstacle, near square
9      ``frontier_far``    frontier cells in the far square / ``frontier_scale``,
                           capped at 1
=====  ==================  =====================================================

Absolute node positions in pixels travel beside them in ``NODE_POSITIONS`` for planners
and transforms that work in map coordinates (the classical planners, Kalman fusion).

A graph with more nodes than ``max_nodes`` raises :class:`NodeLimitError`, or with
``bounded`` set is shown as a full-density window around the robot plus a rarefied rest
(:mod:`grate.envs.window`); ``node_count`` and ``current_node`` then count and index the
rows shown.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Optional

import numba
import numpy as np
import torch

from grate import keys
from grate.envs.window import bounded_view
from grate.sim.exploration import Exploration
from grate.sim.frontiers import POOLED_OCCUPIED, POOLED_UNKNOWN

__all__ = [
    "CONTEXT_FEATURE_NAMES",
    "FEATURE_NAMES",
    "SQUARE_SYMMETRIES",
    "NodeLimitError",
    "ObservationLayout",
    "build_observation",
    "follow_policy_layout",
    "layout_version_of_width",
    "path_distances",
    "reflect_offsets",
]

#: Column names of ``NODE_FEATURES``, in order (see the module docstring).
FEATURE_NAMES = ("dx", "dy", "utility", "visited", "current", "path_distance")
#: Column names of the belief-context columns that follow with ``context`` on.
CONTEXT_FEATURE_NAMES = ("unknown_near", "unknown_far", "occupied_near", "frontier_far")
UTILITY_COLUMN = FEATURE_NAMES.index("utility")
VISITED_COLUMN = FEATURE_NAMES.index("visited")
CURRENT_COLUMN = FEATURE_NAMES.index("current")
PATH_DISTANCE_COLUMN = FEATURE_NAMES.index("path_distance")
DX_COLUMN, DY_COLUMN = FEATURE_NAMES.index("dx"), FEATURE_NAMES.index("dy")

SQUARE_SYMMETRIES = torch.tensor([[fx, fy, swap] for swap in (0, 1) for fy in (0, 1) for fx in (0, 1)], dtype=torch.bool)
"""``(8, 3)`` bool: the 8 symmetries of the square as (negate ``dx``, negate ``dy``, then swap
them); row 0 is the identity."""


def reflect_offsets(features: torch.Tensor, symmetry: torch.Tensor) -> torch.Tensor:
    """``features`` with each state's robot-centred offsets mapped by one symmetry of the square.

    Every other column (distances, utility, flags) is invariant under these maps, and so is
    the slot order, which follows the neighbour table, not directions.

    **Shapes:** ``features (*B, N, F)``, ``symmetry (*B, 3)`` bool (rows of
    :data:`SQUARE_SYMMETRIES`) → a new ``(*B, N, F)`` tensor.
    """
    signs = torch.where(symmetry[..., :2], -1.0, 1.0).to(features.dtype)  # (*B, 2)
    dx, dy = features[..., DX_COLUMN] * signs[..., :1], features[..., DY_COLUMN] * signs[..., 1:]
    swap = symmetry[..., 2:]
    features = features.clone()
    features[..., DX_COLUMN] = torch.where(swap, dy, dx)
    features[..., DY_COLUMN] = torch.where(swap, dx, dy)
    return features


class NodeLimitError(RuntimeError):
    """The graph outgrew the observation's ``max_nodes`` padding."""


@dataclass(frozen=True)
class ObservationLayout:
    """Padding sizes and the normalisation constants of node features.

    Args:
        max_nodes: ``N``, rows of the padded node tables.
        k: ``K``, neighbour slots per node.
        position_scale: pixels per unit of the relative coordinates and path distances.
        utility_scale: utility is divided by this and clipped to 1.
        distance_cap: path distances (in units of ``position_scale``) are clipped to this;
            unreachable nodes get it too.
        bounded: a graph larger than ``max_nodes`` is shown as a window around the robot plus
            a rarefied rest instead of raising :class:`NodeLimitError` (for policies, which
            act among the robot's neighbours only; the planners that check the observation
            against the episode need the whole graph). None: off in the env; ``grate-eval``
            and ``grate-explore`` turn it on for the learned planners.
        window_share: share of ``max_nodes`` shown at full density when ``bounded``.
        context: add the four belief-context columns (layout 3, see the module docstring).
            None: off in the env; the apps and the planning API set it to what their
            policy was trained on (:func:`follow_policy_layout`).
        context_near, context_far: half-sizes in pixels of the squares they read (rounded
            to whole pooled cells).
        frontier_scale: frontier cells per unit of ``frontier_far``.
    """

    max_nodes: int = 320
    k: int = 25
    position_scale: float = 100.0
    utility_scale: float = 50.0
    distance_cap: float = 20.0
    bounded: Optional[bool] = None
    window_share: float = 0.7
    context: Optional[bool] = None
    context_near: float = 80.0
    context_far: float = 160.0
    frontier_scale: float = 100.0

    def __post_init__(self) -> None:
        if self.max_nodes < 2 or self.max_nodes > np.iinfo(np.int16).max:
            raise ValueError(f"max_nodes must be in [2, 32767] (the neighbour table is int16), got {self.max_nodes}")
        for name in ("position_scale", "utility_scale", "distance_cap", "context_near", "context_far",
                     "frontier_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0 < self.window_share < 1:
            raise ValueError(f"window_share must lie strictly between 0 and 1, got {self.window_share!r}")

    @property
    def version(self) -> int:
        """The feature layout's version, stored with every exported policy so that a network
        trained on another layout is refused: 1 were absolute ``x/640, y/480`` coordinates
        (no longer emitted), 2 the robot-centred features, 3 those and the belief context."""
        return keys.CONTEXT_LAYOUT_VERSION if self.context else keys.OBSERVATION_LAYOUT_VERSION

    @property
    def feature_names(self) -> tuple[str, ...]:
        """The names of the ``F`` columns of ``NODE_FEATURES``, in order."""
        return FEATURE_NAMES + (CONTEXT_FEATURE_NAMES if self.context else ())

    @property
    def num_features(self) -> int:
        """``F``, the width of ``NODE_FEATURES``."""
        return len(self.feature_names)


def layout_version_of_width(num_features: int) -> int:
    """The layout whose ``NODE_FEATURES`` rows have ``num_features`` columns (a model's
    ``node_dim``): 6 → 2, 10 → 3.

    Raises:
        ValueError: no layout has that width.
    """
    widths = {len(FEATURE_NAMES): keys.OBSERVATION_LAYOUT_VERSION,
              len(FEATURE_NAMES) + len(CONTEXT_FEATURE_NAMES): keys.CONTEXT_LAYOUT_VERSION}
    if num_features not in widths:
        raise ValueError(f"node_dim={num_features} matches no observation layout (6: layout 2; 10: layout 3, "
                         "the belief context, env.layout.context=true)")
    return widths[num_features]


def follow_policy_layout(layout: ObservationLayout, version: int | None, *, source: str = "the policy",
                         key: str = "env.layout.context") -> ObservationLayout:
    """``layout`` with ``context`` set for a policy trained on layout ``version``.

    None (a planner without a network) leaves ``layout`` as it is. An explicit ``context``
    (not None) that contradicts the policy is an error rather than silently overridden.

    Raises:
        ValueError: ``version`` is not 2 or 3, or ``layout.context`` was set to the other one
            (naming ``key``, ``source`` and both layouts).
    """
    if version is None:
        return layout
    if version not in keys.EMITTED_LAYOUT_VERSIONS:
        raise ValueError(f"{source} was trained on observation layout {version}; this grate emits layouts "
                         f"{' and '.join(map(str, keys.EMITTED_LAYOUT_VERSIONS))}")
    wanted = version == keys.CONTEXT_LAYOUT_VERSION
    if layout.context is not None and bool(layout.context) != wanted:
        raise ValueError(f"{key}={str(bool(layout.context)).lower()} gives observation layout {layout.version}, but "
                         f"{source} reads layout {version}; drop {key} or set it {str(wanted).lower()}")
    return replace(layout, context=wanted)


@numba.njit(cache=True, nogil=True)
def _shortest_paths(lengths, neighbours, degree, sources, limit, out):
    """Dijkstra from each of ``sources`` ``(S,)`` into ``out`` ``(S, n)``, on the first
    ``degree`` slots of each row of ``neighbours`` ``(n, K)`` with edge ``lengths`` ``(n, K)``;
    nodes farther than ``limit`` are left at ``inf``.

    A binary heap with lazy deletion (at most one entry per relaxation, so ``E + 1``).
    Settling order does not change the distances: each is the least over all paths of the
    left-to-right float sum of its edge lengths, however the search reaches it.
    """
    n = neighbours.shape[0]
    capacity = 1
    for u in range(n):
        capacity += degree[u]
    heap_d = np.empty(capacity, dtype=np.float64)
    heap_v = np.empty(capacity, dtype=np.int64)
    settled = np.empty(n, dtype=np.bool_)
    for q in range(sources.shape[0]):
        dist = out[q]
        dist[:] = np.inf
        settled[:] = False
        dist[sources[q]] = 0.0
        heap_d[0] = 0.0
        heap_v[0] = sources[q]
        size = 1
        while size > 0:
            d = heap_d[0]
            u = heap_v[0]
            size -= 1
            # Sift the last entry down from the root.
            last_d = heap_d[size]
            last_v = heap_v[size]
            i = 0
            while True:
                c = 2 * i + 1
                if c >= size:
                    break
                if c + 1 < size and heap_d[c + 1] < heap_d[c]:
                    c += 1
                if heap_d[c] >= last_d:
                    break
                heap_d[i] = heap_d[c]
                heap_v[i] = heap_v[c]
                i = c
            heap_d[i] = last_d
            heap_v[i] = last_v
            if settled[u]:
                continue
            if d > limit:
                # Every node left is farther still; drop their tentative distances.
                for v in range(n):
                    if not settled[v]:
                        dist[v] = np.inf
                break
            settled[u] = True
            for s in range(degree[u]):
                v = neighbours[u, s]
                if settled[v]:
                    continue
                nd = d + lengths[u, s]
                if nd < dist[v]:
                    dist[v] = nd
                    # Sift the new entry up from the end.
                    i = size
                    size += 1
                    while i > 0:
                        p = (i - 1) // 2
                        if heap_d[p] <= nd:
                            break
                        heap_d[i] = heap_d[p]
                        heap_v[i] = heap_v[p]
                        i = p
                    heap_d[i] = nd
                    heap_v[i] = v


def path_distances(
    positions: np.ndarray,
    neighbours: np.ndarray,
    degree: np.ndarray,
    source,
    *,
    lengths: np.ndarray | None = None,
    limit: float = np.inf,
) -> np.ndarray:
    """Shortest path lengths in px from node ``source`` along the graph's edges.

    **Shapes:** ``positions (n, 2)``, ``neighbours (n, K)``, ``degree (n,)``, ``source`` an
    int -> ``(n,)``, or ``(S,)`` ints -> ``(S, n)`` (``inf`` where unreachable, or farther
    than ``limit``). ``lengths (n, K)``: the slots' edge lengths when already known (as
    :attr:`InformativeGraph.lengths <grate.sim.graph.InformativeGraph.lengths>`), else
    computed from ``positions``.
    """
    degree = np.asarray(degree, dtype=np.int64)
    if lengths is None:
        n, k = neighbours.shape
        real = np.arange(k)[None, :] < degree[:, None]
        rows = np.repeat(np.arange(n), degree)
        lengths = np.zeros((n, k), dtype=np.float64)
        # Nodes that share a position (never in the env's graphs) stay 1e-6 px apart.
        lengths[real] = np.maximum(
            np.hypot(*(positions[rows] - positions[neighbours[real]]).T.astype(np.float64)), 1e-6
        )
    sources = np.atleast_1d(np.asarray(source, dtype=np.int64))
    out = np.empty((sources.shape[0], neighbours.shape[0]), dtype=np.float64)
    _shortest_paths(lengths, neighbours, degree, sources, float(limit), out)
    return out[0] if np.ndim(source) == 0 else out


@numba.njit(cache=True, nogil=True)
def _fill_nodes(
    positions, neighbours, degree, utility, visited, distance, current, position_scale, utility_scale,
    distance_cap, features, node_positions, node_mask, neighbour_table, edge_mask,
):
    """Write the node rows of the padded tables (all zero on entry; ``neighbour_table``
    uninitialised): ``features (N, F)``, ``node_positions (N, 2)``, ``node_mask (N,)``,
    ``neighbour_table (N, K)`` int16 and ``edge_mask (N, K)`` from the graph's ``(n, ...)``
    arrays and the path ``distance (n,)`` in px (see the module docstring)."""
    n = positions.shape[0]
    n_max, k = neighbour_table.shape
    cx = positions[current, 0]
    cy = positions[current, 1]
    for i in range(n):
        node_positions[i, 0] = positions[i, 0]
        node_positions[i, 1] = positions[i, 1]
        features[i, 0] = np.float64(positions[i, 0] - cx) / position_scale
        features[i, 1] = np.float64(positions[i, 1] - cy) / position_scale
        features[i, UTILITY_COLUMN] = min(utility[i] / utility_scale, 1.0)
        features[i, VISITED_COLUMN] = visited[i]
        features[i, PATH_DISTANCE_COLUMN] = min(distance[i] / position_scale, distance_cap)
        node_mask[i] = True
        for s in range(k):
            neighbour_table[i, s] = neighbours[i, s]
            edge_mask[i, s] = s < degree[i]
    features[current, CURRENT_COLUMN] = 1.0
    # Padded rows and slots point at their own node so any gather over them stays in range.
    for i in range(n, n_max):
        for s in range(k):
            neighbour_table[i, s] = i


@numba.njit(cache=True, nogil=True)
def _fill_context(pooled, frontier, cell, near, far, frontier_scale, node_positions, count, first_column, features):
    """Write the belief-context columns ``first_column .. first_column + 3`` of the first
    ``count`` rows of ``features (N, F)`` from the pooled ranks and frontier grid
    ``(h, w)`` (see the module docstring); ``near`` / ``far`` are half-sizes in pooled
    cells. Summed-area tables make each square a four-term sum."""
    h, w = pooled.shape
    unknown = np.zeros((h + 1, w + 1), np.int32)
    occupied = np.zeros((h + 1, w + 1), np.int32)
    fronts = np.zeros((h + 1, w + 1), np.int32)
    for r in range(h):
        u = o = f = 0
        for c in range(w):
            rank = pooled[r, c]
            u += rank == POOLED_UNKNOWN
            o += rank == POOLED_OCCUPIED
            f += frontier[r, c]
            unknown[r + 1, c + 1] = unknown[r, c + 1] + u
            occupied[r + 1, c + 1] = occupied[r, c + 1] + o
            fronts[r + 1, c + 1] = fronts[r, c + 1] + f
    near_area = np.float64((2 * near + 1) * (2 * near + 1))
    far_area = np.float64((2 * far + 1) * (2 * far + 1))
    for i in range(count):
        c = min(max(np.int64(node_positions[i, 0]) // cell, 0), w - 1)
        r = min(max(np.int64(node_positions[i, 1]) // cell, 0), h - 1)
        for half, table, out, area in ((near, unknown, 0, near_area), (far, unknown, 1, far_area),
                                       (near, occupied, 2, near_area), (far, fronts, 3, 1.0)):
            r0, r1 = max(r - half, 0), min(r + half + 1, h)
            c0, c1 = max(c - half, 0), min(c + half + 1, w)
            total = table[r1, c1] - table[r0, c1] - table[r1, c0] + table[r0, c0]
            value = total / area if out < 3 else min(total / frontier_scale, 1.0)
            features[i, first_column + out] = value


def build_observation(episode: Exploration, layout: ObservationLayout) -> dict[str, np.ndarray]:
    """The observation of ``episode`` as numpy arrays (shapes in :mod:`grate.keys`).

    Raises:
        NodeLimitError: the graph has more nodes than ``layout.max_nodes`` (and
            ``layout.bounded`` is off).
    """
    graph = episode.graph
    n, n_max, k = graph.num_nodes, layout.max_nodes, layout.k
    current = episode.current_node
    if n <= n_max:
        # Nodes past the cap all read distance_cap, so the search stops there.
        limit = layout.distance_cap * layout.position_scale
        distance = path_distances(graph.positions, graph.neighbours, graph.degree, current, lengths=graph.lengths,
                                  limit=limit)
        rows = (graph.positions, graph.neighbours, graph.degree, graph.utility, graph.visited, distance, current)
    elif layout.bounded:
        distance = path_distances(graph.positions, graph.neighbours, graph.degree, current, lengths=graph.lengths)
        view = bounded_view(graph.positions, graph.neighbours, graph.degree, graph.utility, graph.visited, distance,
                            current, max_nodes=n_max, window_share=layout.window_share,
                            cell=2.0 * episode.config.graph.node_spacing)
        rows = (view.positions, view.neighbours, view.degree, view.utility, view.visited, view.distance, view.current)
        n, current = view.positions.shape[0], view.current
    else:
        raise NodeLimitError(
            f"map {episode.map.name!r} needs {n} graph nodes but max_nodes={n_max}; "
            "raise the env's max_nodes setting (env.layout.max_nodes=...), or show large graphs "
            "as a window plus a rarefied rest (env.layout.bounded=true)"
        )
    features = np.zeros((n_max, layout.num_features), dtype=np.float32)
    node_positions = np.zeros((n_max, 2), dtype=np.float32)
    node_mask = np.zeros(n_max, dtype=bool)
    neighbours = np.empty((n_max, k), dtype=np.int16)
    edge_mask = np.zeros((n_max, k), dtype=bool)
    _fill_nodes(
        *rows,
        layout.position_scale,
        layout.utility_scale,
        layout.distance_cap,
        features,
        node_positions,
        node_mask,
        neighbours,
        edge_mask,
    )
    if layout.context:
        grid = episode.frontier_grid
        _fill_context(grid.pooled, grid.mask, grid.cell, round(layout.context_near / grid.cell),
                      round(layout.context_far / grid.cell), layout.frontier_scale, node_positions, n,
                      len(FEATURE_NAMES), features)
    x, y = episode.position
    return {
        keys.NODE_FEATURES: features,
        keys.NODE_POSITIONS: node_positions,
        keys.NODE_MASK: node_mask,
        keys.NEIGHBOURS: neighbours,
        keys.EDGE_MASK: edge_mask,
        keys.CURRENT_NODE: np.array([current], dtype=np.int64),
        keys.NODE_COUNT: np.array([n], dtype=np.int64),
        keys.ROBOT_POSITION: np.array([x, y], dtype=np.float32),
        keys.ACTION_MASK: edge_mask[current].copy(),
        keys.TRAVEL_DISTANCE: np.array([episode.travel_distance], dtype=np.float32),
        keys.EXPLORED: np.array([episode.explored_fraction], dtype=np.float32),
    }
