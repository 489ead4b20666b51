"""The planner's own map: belief, frontiers and informative graph, kept up to date from the
occupancy grids a robot's SLAM publishes.

The map lives on a *canvas* at the planner's scale (0.1 m cells), in image orientation (row 0
at the top), anchored at the top-left corner of the first grid it was given: canvas cell
``(row, col)`` is anchor cell ``(row - offset_row, col - offset_col)``, and anchor cell
``(r, c)`` covers ``x ∈ [ax + c·res, ax + (c+1)·res)``, ``y ∈ (ay − (r+1)·res, ay − r·res]``.
The canvas reaches a margin beyond the grid, so a SLAM map can grow for a while before the
canvas must; it grows, and moves its offset, by whole multiples of the lattice and pooling
cells, so graph nodes never move in the map frame.

Each update resamples only the part of the new grid that differs from the previous one (the
whole grid when its size, resolution or origin changed) and hands the changed canvas box to
the incremental frontier and graph updates of :mod:`grate.sim` (exact for cells going from
unknown to known). A known cell that changes (loop closure, a moving object) or a canvas that
must grow rebuilds the graph from the belief; visited flags are kept by position.

The object also has the attributes of a :class:`~grate.sim.exploration.Exploration` that the
observation builder and the planners read (``graph``, ``current_node``, ``belief``,
``frontiers``, ``config``, ``position``, ``valid_slots`` …), so every planner decides on it
unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from grate.maps.occupancy import RANK_FREE, OccupancyGrid, occupancy_ranks, resample_ranks
from grate.sim.belief import FREE, OCCUPIED, UNKNOWN, first_blocking_code, new_belief
from grate.sim.exploration import RobotOnGraph, SimConfig
from grate.sim.graph import InformativeGraph

__all__ = ["LiveMap"]

# Rank (free 0, unknown 1, occupied 2) -> belief code.
_RANK_TO_CODE = np.array([FREE, UNKNOWN, OCCUPIED], dtype=np.uint8)
_EPS = 1e-6


@dataclass(frozen=True)
class _Geometry:
    shape: tuple[int, int]
    resolution: float
    origin: tuple[float, float]


class LiveMap(RobotOnGraph):
    """Belief, frontiers and graph on a growing canvas (see the module docstring).

    Args:
        sim: sensor, graph and frontier settings (pixels at ``resolution``).
        resolution: metres per canvas cell.
        margin_m: free room kept around the grid when the canvas is made or grown.
        free_max, occupied_min: grid values ``0..free_max`` are free, ``>= occupied_min``
            occupied, the rest unknown.
    """

    def __init__(self, sim: SimConfig, resolution: float, margin_m: float, free_max: int, occupied_min: int):
        self.config = sim
        self.resolution = float(resolution)
        g = sim.graph
        self._align = math.lcm(g.node_spacing, g.frontier_cell)
        self._margin = self._align * max(1, math.ceil(margin_m / self.resolution / self._align))
        self._free_max, self._occupied_min = int(free_max), int(occupied_min)
        self.map = SimpleNamespace(name="live")
        self.anchor: tuple[float, float] | None = None  # metres: left x, top y of the first grid
        self.offset = (0, 0)  # canvas (row, col) of anchor cell (0, 0)
        self.belief = new_belief((0, 0))
        self.graph: InformativeGraph | None = None
        self.current_node = 0
        self.steps = 0
        self.travel_distance = 0.0
        self.explored_fraction = 0.0  # no ground truth: unknown, reported as 0
        self.rebuilds = 0
        self._start: tuple[float, float] | None = None  # node 0, metres
        self._visited_xy: set[tuple[int, int]] = set()  # anchor cells of visited nodes
        self._grid: np.ndarray | None = None
        self._geometry: _Geometry | None = None
        self._extent: tuple[float, float, float, float] | None = None  # x0, y0, x1, y1 of the grid, metres

    # ------------------------------------------------------------------ geometry
    @property
    def shape(self) -> tuple[int, int]:
        return self.belief.shape

    def to_canvas(self, x: float, y: float) -> tuple[int, int]:
        """Canvas pixel ``(col, row)`` holding map-frame point ``(x, y)`` (may lie outside)."""
        ax, ay = self.anchor
        col = math.floor((x - ax) / self.resolution + _EPS) + self.offset[1]
        # A point on a cell edge belongs to the cell above it, as in the OccupancyGrid frame.
        row = math.floor((ay - y) / self.resolution - _EPS) + self.offset[0]
        return col, row

    def to_metres(self, px: np.ndarray) -> np.ndarray:
        """Map-frame metres of the centres of canvas pixels ``(M, 2)`` ``(col, row)``."""
        ax, ay = self.anchor
        px = np.asarray(px, dtype=np.float64).reshape(-1, 2)
        x = ax + (px[:, 0] - self.offset[1] + 0.5) * self.resolution
        y = ay - (px[:, 1] - self.offset[0] + 0.5) * self.resolution
        return np.stack([x, y], axis=1)

    def contains(self, x: float, y: float) -> bool:
        """Whether ``(x, y)`` lies on the last grid."""
        x0, y0, x1, y1 = self._extent
        return x0 <= x < x1 and y0 <= y < y1

    # ------------------------------------------------------------------ updates
    def update(self, grid: OccupancyGrid) -> None:
        """Bring belief, frontiers and (if made) the graph up to date with ``grid``
        (validated by the caller)."""
        data, res = grid.data, float(grid.resolution)
        geometry = _Geometry(data.shape, res, (float(grid.origin[0]), float(grid.origin[1])))
        gx, gy = geometry.origin
        extent = (gx, gy, gx + data.shape[1] * res, gy + data.shape[0] * res)
        if self.anchor is None:
            self._make_canvas(extent)
        window = self._target_window(extent)  # anchor cells (r0, r1, c0, c1) the grid covers
        if not self._inside_canvas(window):
            self._grow(window)
        if geometry == self._geometry:
            changed = data != self._grid
            rows = np.flatnonzero(changed.any(axis=1))
            if rows.size == 0:
                self._extent = extent
                return
            cols = np.flatnonzero(changed[rows[0] : rows[-1] + 1].any(axis=0))
            x0, x1 = gx + cols[0] * res, gx + (cols[-1] + 1) * res
            y0, y1 = gy + rows[0] * res, gy + (rows[-1] + 1) * res
            window = self._target_window((x0, y0, x1, y1))
        self._grid = data.copy()
        self._geometry = geometry
        self._extent = extent
        self._write(data, geometry, window)

    def _target_window(self, extent: tuple[float, float, float, float]) -> tuple[int, int, int, int]:
        ax, ay = self.anchor
        x0, y0, x1, y1 = extent
        res = self.resolution
        c0 = math.floor((x0 - ax) / res + _EPS)
        c1 = math.ceil((x1 - ax) / res - _EPS)
        r0 = math.floor((ay - y1) / res + _EPS)
        r1 = math.ceil((ay - y0) / res - _EPS)
        return r0, r1, c0, c1

    def _inside_canvas(self, window: tuple[int, int, int, int]) -> bool:
        r0, r1, c0, c1 = window
        h, w = self.shape
        return r0 + self.offset[0] >= 0 and c0 + self.offset[1] >= 0 and r1 + self.offset[0] <= h and c1 + self.offset[1] <= w

    def _make_canvas(self, extent: tuple[float, float, float, float]) -> None:
        x0, _, _, y1 = extent
        self.anchor = (x0, y1)
        m, a = self._margin, self._align
        r0, r1, c0, c1 = self._target_window(extent)
        h = -(-(r1 - r0 + 2 * m) // a) * a
        w = -(-(c1 - c0 + 2 * m) // a) * a
        self.offset = (m - r0, m - c0)
        self.belief = new_belief((h, w))
        self._frontier_grid = self.config.frontier_grid(self.belief)

    def _grow(self, window: tuple[int, int, int, int]) -> None:
        """A larger canvas holding the old one and ``window`` with the margin; rebuilds the graph."""
        r0, r1, c0, c1 = window
        h, w = self.shape
        orow, ocol = self.offset
        m, a = self._margin, self._align
        # Old canvas in anchor cells: rows [-orow, h - orow), cols [-ocol, w - ocol).
        top = min(-orow, r0 - m)
        left = min(-ocol, c0 - m)
        top, left = (top // a) * a, (left // a) * a  # floor to multiples of `a`
        bottom = max(h - orow, r1 + m)
        right = max(w - ocol, c1 + m)
        new_h = -(-(bottom - top) // a) * a
        new_w = -(-(right - left) // a) * a
        belief = new_belief((new_h, new_w))
        dr, dc = -orow - top, -ocol - left  # where the old canvas lands
        belief[dr : dr + h, dc : dc + w] = self.belief
        self.belief = belief
        self.offset = (-top, -left)
        self._frontier_grid = self.config.frontier_grid(self.belief)
        if self.graph is not None:
            self._rebuild_graph()

    def _write(self, data: np.ndarray, geometry: _Geometry, window: tuple[int, int, int, int]) -> None:
        """Resample the grid into the anchor cells ``window`` and apply the changes."""
        r0, r1, c0, c1 = window
        ax, ay = self.anchor
        res = self.resolution
        gres, (gx, gy) = geometry.resolution, geometry.origin
        # Target window in the OccupancyGrid orientation: its lower-left corner.
        tx, ty = ax + c0 * res, ay - r1 * res
        # The source cells it overlaps, one more on each side, clipped to the grid.
        s_c0 = max(math.floor((tx - gx) / gres) - 1, 0)
        s_c1 = min(math.ceil((tx + (c1 - c0) * res - gx) / gres) + 1, data.shape[1])
        s_r0 = max(math.floor((ty - gy) / gres) - 1, 0)
        s_r1 = min(math.ceil((ty + (r1 - r0) * res - gy) / gres) + 1, data.shape[0])
        ranks = occupancy_ranks(data[s_r0:s_r1, s_c0:s_c1], self._free_max, self._occupied_min)
        origin = (gx + s_c0 * gres, gy + s_r0 * gres)
        # Cells at the grid's edge take what the grid says about their covered part only, so a
        # grid that moves by a fraction of a cell never turns known cells unknown.
        block = resample_ranks(ranks, gres, origin, res, (tx, ty), (r1 - r0, c1 - c0), outside=RANK_FREE)
        codes = _RANK_TO_CODE[block[::-1]]  # image orientation
        cr0, cc0 = r0 + self.offset[0], c0 + self.offset[1]
        view = self.belief[cr0 : cr0 + codes.shape[0], cc0 : cc0 + codes.shape[1]]
        changed = codes != view
        rows = np.flatnonzero(changed.any(axis=1))
        if rows.size == 0:
            return
        cols = np.flatnonzero(changed.any(axis=0))
        monotone = not np.any(view[changed] != UNKNOWN)
        view[changed] = codes[changed]
        box = (cc0 + int(cols[0]), cr0 + int(rows[0]), cc0 + int(cols[-1]), cr0 + int(rows[-1]))
        self._frontier_grid.update(self.belief, box)
        if self.graph is None:
            return
        if monotone:
            self.graph.update(self.belief, self._frontier_grid.mask, box)
        else:
            self._rebuild_graph()

    # ------------------------------------------------------------------ graph
    def make_graph(self, start_px: tuple[int, int]) -> None:
        """Build the graph with node 0 at canvas pixel ``start_px`` (the robot's first cell)."""
        self._start = tuple(self.to_metres(np.array(start_px))[0])
        self._new_graph(start_px)
        self.current_node = 0

    def _new_graph(self, start_px: tuple[int, int]) -> None:
        h, w = self.shape
        self.graph = InformativeGraph((h, w), start_px, self.config.graph)
        self.graph.update(self.belief, self._frontier_grid.mask, (0, 0, w - 1, h - 1))

    def _rebuild_graph(self) -> None:
        """The graph of the current belief from scratch; visited flags kept by position."""
        current = self.to_metres(self.graph.positions[self.current_node])[0]
        self._new_graph(self.to_canvas(*self._start))
        positions = self.graph.positions - np.array([self.offset[1], self.offset[0]])
        for i, (x, y) in enumerate(positions):
            if (int(x), int(y)) in self._visited_xy:
                self.graph.mark_visited(i)
        self.current_node = self.node_at(*self.to_canvas(*current))
        self.rebuilds += 1

    def node_at(self, col: int, row: int) -> int:
        """The node on canvas pixel ``(col, row)``, or the nearest node."""
        d = np.abs(self.graph.positions - np.array([col, row])).sum(axis=1)
        return int(np.argmin(d))

    def mark_visited(self, node: int) -> None:
        self.graph.mark_visited(node)
        x, y = self.graph.positions[node]
        self._visited_xy.add((int(x) - self.offset[1], int(y) - self.offset[0]))

    def nearest_node(self, col: int, row: int, max_checks: int = 16) -> int:
        """The nearest node in line of sight of canvas pixel ``(col, row)`` (of the nearest
        ``max_checks``), else the nearest node."""
        positions = self.graph.positions
        d2 = ((positions - np.array([col, row])) ** 2).sum(axis=1)
        order = np.argsort(d2, kind="stable")[:max_checks]
        if self.belief[row, col] == FREE:
            for i in order:
                x, y = positions[i]
                if first_blocking_code(self.belief, int(x), int(y), col, row) == FREE:
                    return int(i)
        return int(order[0])

    def nearest_free_pixel(self, col: int, row: int) -> tuple[int, int] | None:
        """The known-free canvas pixel nearest to ``(col, row)``, or None if there is none."""
        free_rows, free_cols = np.nonzero(self.belief == FREE)
        if free_rows.size == 0:
            return None
        i = int(np.argmin((free_cols - col) ** 2 + (free_rows - row) ** 2))
        return int(free_cols[i]), int(free_rows[i])
