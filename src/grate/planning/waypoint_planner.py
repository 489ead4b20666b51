"""The planning API: ``WaypointPlanner.plan(occupancy grid, pose) → next waypoint``.

A robot's software calls :meth:`WaypointPlanner.plan` in a loop (a few times a second) with
the latest SLAM occupancy grid and the robot's pose, and drives to the waypoint it returns::

    planner = WaypointPlanner(WaypointPlannerConfig(planner="grate"))
    while True:
        plan = planner.plan(grid, (x, y))        # grid: nav_msgs/OccupancyGrid-like, or numpy
        if plan.complete:
            break
        drive_towards(plan.waypoint)             # metres, in the grid's frame

**Input.** ``grid`` is an :class:`~grate.maps.OccupancyGrid`, any object shaped like a ROS
``nav_msgs/OccupancyGrid`` message (``.info.width``, ``.info.height``, ``.info.resolution``,
``.info.origin.position.x/y``, flat row-major ``.data``), or an ``(H, W)`` int8 numpy array
with ``resolution=`` and ``origin=``: ``-1`` unknown, ``0`` … ``100`` occupancy, row 0 at the
origin. Values ``0`` … ``free_max`` (25) are free, ``occupied_min`` (65) … ``100`` occupied,
the rest unknown. ``pose`` is ``(x, y)`` or ``(x, y, yaw)`` in metres in the grid's frame
(the yaw is not used). No ROS installation is needed; nothing here imports ``rclpy``.

**What it keeps.** Its own map at the planner's scale (0.1 m per cell, the policies' training
scale: 8 m sensor, 1.8 m node spacing), resampled conservatively from the grid (a cell is free
only if all of it is), with the frontiers and the informative graph updated incrementally
from the part of the grid that changed; a grid that grows or whose origin moves is followed
(see :mod:`grate.planning.live_map`). The first pose becomes node 0, as the start is in the
simulator.

**Where the robot is.** The pose is placed on the nearest graph node in line of sight (it
need not stand on a node). A pose in an occupied or unknown cell (the resampling makes cells
next to walls non-free) is placed on the nearest node anyway with ``blocked_pose="nearest"``
(the default; on the first call node 0 goes to the nearest known-free cell), or refused with a
:class:`PlanningInputError` with ``blocked_pose="error"``.

**When it decides.** As the simulator does, once per node: when the robot's node changes it
marks the node visited and asks the planner for the next waypoint, one graph edge away;
while the robot is still on its way it keeps that waypoint, unless the waypoint stopped being
a neighbour (the graph changed), in which case it decides again. Exploration is complete when
no graph node observes a frontier (the simulator's ``frontier`` done rule). While no graph
edge leaves the robot's node yet (a first grid that knows too little), the answer has no
waypoint and is not complete: call again with the next grid.

**Planners.** Every registered planner works behind it (``make_planner(name)``: ``grate``,
the shipped learned policy, by default; ``nearest``, ``utility``, ``random``, ``ariadne``,
``tare_local``, ``nbvp``), except the privileged ``oracle`` and ``rollout``, which read a
ground truth that a live grid does not have. Optional Kalman waypoint fusion
(``kalman=True``; a classical planner then needs ``temperature > 0``), a back-and-forth guard
(:class:`~grate.planning.guards.BackAndForthGuard`) and the loop fallback to the nearest
frontier (:class:`~grate.planners.guard.LoopGuard`), both on by default.

**Errors.** Bad input raises :class:`PlanningInputError` (a ``ValueError``) with one clear
message: a NaN or out-of-map pose, a wrong dtype or shape, an empty or all-unknown grid, a
resolution ≤ 0, occupancy values outside −1 … 100. Input is checked before anything changes
(a pose refused under ``blocked_pose="error"`` only after the valid grid was taken in), so the
planner stays usable after an error.
"""

from __future__ import annotations

import math
import numbers
import time
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from grate import keys
from grate.envs.observation import ObservationLayout, build_observation, follow_policy_layout
from grate.maps.occupancy import PLANNER_RESOLUTION, OccupancyGrid
from grate.planners.base import get_planner_entry, make_planner
from grate.planners.episode import EpisodePlanner
from grate.planners.guard import LARGE_MAP_FAR_FRONTIER_PX, LoopGuard, LoopGuardConfig, NodeHistoryGuard
from grate.planners.learned import LearnedPlanner
from grate.planning.guards import BackAndForthGuard
from grate.planning.live_map import LiveMap
from grate.sim.belief import FREE
from grate.sim.exploration import SimConfig
from grate.transforms.kalman import ConstantVelocityKalmanFilter, KalmanConfig, with_kalman_fusion

__all__ = ["PlanningInputError", "WaypointPlan", "WaypointPlanner", "WaypointPlannerConfig"]

BlockedPose = Literal["nearest", "error"]


class PlanningInputError(ValueError):
    """An occupancy grid or pose that the planner cannot use; the message says what to fix."""


@dataclass
class WaypointPlannerConfig:
    """Settings of :class:`WaypointPlanner`.

    Args:
        planner: registry name of the planner (``grate``: the shipped learned policy).
        planner_options: keyword options of that planner (e.g. ``{"temperature": 0.5}``).
        kalman: fuse the planner's distribution with a constant-velocity Kalman prediction of
            the next waypoint (:mod:`grate.transforms.kalman`).
        kalman_filter: the filter's settings.
        back_and_forth_guard: never reverse twice in a row
            (:class:`~grate.planning.guards.BackAndForthGuard`).
        loop_guard: the loop fallback to the nearest frontier
            (:class:`~grate.planners.guard.LoopGuardConfig`; ``enabled`` switches it). By
            default the fallback also drives while every frontier is farther than
            :data:`~grate.planners.guard.LARGE_MAP_FAR_FRONTIER_PX` along the graph: a live map
            can outgrow a policy's view at any time, which is where the evaluation apps set
            the same rule.
        sim: sensor, graph and frontier settings, in cells of ``resolution`` (the simulator's).
        layout: observation normalisation. The whole graph reaches a classical planner (the
            padding grows with it); a learned planner sees at most ``layout.max_nodes`` rows, a
            window around the robot plus a rarefied rest (:mod:`grate.envs.window`), unless
            ``layout.bounded`` is False.
        resolution: metres per cell of the planner's map (the policies were trained at 0.1).
        margin_m: room the planner's map keeps beyond the grid before it must grow.
        free_max: grid values ``0 … free_max`` are free.
        occupied_min: grid values ``occupied_min … 100`` are occupied.
        blocked_pose: ``"nearest"`` places a pose in an occupied or unknown cell on the
            nearest node; ``"error"`` refuses it.
    """

    planner: str = "grate"
    planner_options: dict[str, Any] = field(default_factory=dict)
    kalman: bool = False
    kalman_filter: KalmanConfig = field(default_factory=KalmanConfig)
    back_and_forth_guard: bool = True
    loop_guard: LoopGuardConfig = field(
        default_factory=lambda: LoopGuardConfig(enabled=True, far_frontier_px=LARGE_MAP_FAR_FRONTIER_PX)
    )
    sim: SimConfig = field(default_factory=SimConfig)
    layout: ObservationLayout = field(default_factory=ObservationLayout)
    resolution: float = PLANNER_RESOLUTION
    margin_m: float = 10.0
    free_max: int = 25
    occupied_min: int = 65
    blocked_pose: BlockedPose = "nearest"

    def __post_init__(self) -> None:
        if self.blocked_pose not in ("nearest", "error"):
            raise ValueError(f"blocked_pose must be 'nearest' or 'error', got {self.blocked_pose!r}")
        if not 0 <= self.free_max < self.occupied_min <= 100:
            raise ValueError(f"need 0 <= free_max < occupied_min <= 100, got {self.free_max} and {self.occupied_min}")
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise ValueError(f"resolution must be a positive number of metres, got {self.resolution!r}")


@dataclass(frozen=True)
class WaypointPlan:
    """One answer of :meth:`WaypointPlanner.plan`.

    Args:
        waypoint: the next waypoint ``(x, y)`` in metres; None once exploration is complete,
            or (with ``complete`` False) while no graph edge leaves the robot's node yet.
        path: ``(P, 2)`` metres: the graph path from the robot's node to the waypoint.
        complete: no graph node observes a frontier any more.
        node: ``(x, y)`` metres of the graph node the pose was placed on.
        replanned: the planner decided in this call (else the waypoint is kept from before).
        guard: ``"back_and_forth"`` or ``"loop"`` where a guard changed the decision.
        steps: decisions taken so far (node changes).
        planning_time_s: wall time of the call.
    """

    waypoint: tuple[float, float] | None
    path: np.ndarray
    complete: bool
    node: tuple[float, float]
    replanned: bool
    guard: str | None
    steps: int
    planning_time_s: float


class WaypointPlanner:
    """Next exploration waypoint from an occupancy grid and the robot's pose (see the module
    docstring).

    Args:
        config: settings (default :class:`WaypointPlannerConfig`: the shipped ``grate``
            policy with both guards).
        planner: a ready planner module instead of ``config.planner`` (any TensorDict
            module writing ``action``).

    Raises:
        ValueError: a privileged planner (``oracle``, ``rollout``), or ``kalman`` with a
            planner that writes no ``probs``.

    Examples:
        >>> import numpy as np
        >>> grid = np.full((80, 80), -1, dtype=np.int8)
        >>> grid[20:60, 10:70] = 0
        >>> planner = WaypointPlanner(WaypointPlannerConfig(planner="nearest"))
        >>> plan = planner.plan(grid, (3.0, 4.0), resolution=0.1, origin=(0.0, 0.0))
        >>> plan.complete, len(plan.waypoint)
        (False, 2)
    """

    def __init__(self, config: WaypointPlannerConfig | None = None, planner: TensorDictModuleBase | None = None):
        self.config = config if config is not None else WaypointPlannerConfig()
        cfg = self.config
        if planner is None:
            entry = get_planner_entry(cfg.planner)
            options = dict(cfg.planner_options)
            if entry.accepts("layout"):
                options.setdefault("layout", cfg.layout)
            if entry.accepts("loop_guard"):  # the learned planners' own guard: this object applies cfg.loop_guard
                options.setdefault("loop_guard", {"enabled": False})
            planner = make_planner(cfg.planner, **options)
        if isinstance(planner, EpisodePlanner):
            if planner.privileged:
                raise ValueError(
                    f"planner {cfg.planner!r} reads the ground truth, which a live occupancy grid does not have; "
                    "choose a planner that decides on the robot's own map"
                )
        if cfg.kalman and keys.PROBS not in planner.out_keys:
            raise ValueError(
                f"kalman=True needs a planner distribution ('{keys.PROBS}'): give a classical planner "
                "planner_options={'temperature': 0.5}, or use a learned planner"
            )
        self.planner = planner
        # A network reads the layout it was trained on; the classical planners read either.
        self._layout = follow_policy_layout(cfg.layout, getattr(planner, "observation_layout", None),
                                            source=f"planner {cfg.planner!r}", key="layout.context")
        # A policy acts among the robot's neighbours, so a large graph reaches it as a bounded
        # view (at most layout.max_nodes rows); the other planners see the whole graph.
        # (also when a learned planner comes wrapped in its own loop guard).
        inner = planner.planner if isinstance(planner, NodeHistoryGuard) else planner
        self._bounded = isinstance(inner, LearnedPlanner) and cfg.layout.bounded is not False
        policy = with_kalman_fusion(planner) if cfg.kalman else planner
        self.back_and_forth = BackAndForthGuard(policy) if cfg.back_and_forth_guard else None
        policy = self.back_and_forth or policy
        self.loop_guard = LoopGuard(policy, cfg.loop_guard) if cfg.loop_guard.enabled else None
        self.policy = self.loop_guard or policy
        self.reset()
        if isinstance(planner, EpisodePlanner):
            planner.attach(self)  # it decides on self.episode, the planner's own map

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the map, the graph and the robot's history (a new exploration)."""
        cfg = self.config
        self._map = LiveMap(cfg.sim, cfg.resolution, cfg.margin_m, cfg.free_max, cfg.occupied_min)
        self._node_px: np.ndarray | None = None  # the robot's node at the last call, anchor px
        self._target: np.ndarray | None = None  # the kept waypoint, anchor px
        self._kalman = ConstantVelocityKalmanFilter(cfg.kalman_filter) if cfg.kalman else None
        for guard in (self.back_and_forth, self.loop_guard):
            if guard is not None:
                guard.reset()

    @property
    def episode(self) -> LiveMap:
        """The planner's map in the shape of a simulator episode (what episode planners read)."""
        return self._map

    @property
    def steps(self) -> int:
        return self._map.steps

    # ------------------------------------------------------------------ the call
    def plan(
        self,
        grid: Any,
        pose: Any,
        *,
        resolution: float | None = None,
        origin: tuple[float, float] | None = None,
    ) -> WaypointPlan:
        """The next waypoint for the robot at ``pose`` on ``grid``.

        Args:
            grid: an :class:`~grate.maps.OccupancyGrid`, a ``nav_msgs/OccupancyGrid``-like
                message, or an ``(H, W)`` int8 array (then ``resolution`` and ``origin`` are
                required).
            pose: ``(x, y)`` or ``(x, y, yaw)`` metres in the grid's frame.
            resolution: metres per cell of an array ``grid``.
            origin: ``(x, y)`` metres of the lower-left corner of cell ``(0, 0)`` of an array
                ``grid``.

        Returns:
            A :class:`WaypointPlan`.

        Raises:
            PlanningInputError: bad grid or pose. Nothing changes then, except that a pose
                refused under ``blocked_pose="error"`` is refused after the (valid) grid was
                taken into the map.
        """
        started = time.perf_counter()
        grid = parse_grid(grid, resolution, origin)
        x, y = parse_pose(pose)
        live = self._map
        x0, y0 = grid.origin
        w_m, h_m = grid.size_m
        if not (x0 <= x < x0 + w_m and y0 <= y < y0 + h_m):
            raise PlanningInputError(
                f"pose ({x:g}, {y:g}) lies outside the grid, which spans x {x0:g}..{x0 + w_m:g} m and "
                f"y {y0:g}..{y0 + h_m:g} m; give the pose in the grid's frame"
            )
        live.update(grid)
        col, row = live.to_canvas(x, y)
        blocked = live.belief[row, col] != FREE
        if blocked and self.config.blocked_pose == "error":
            raise PlanningInputError(
                f"pose ({x:g}, {y:g}) is in an {'occupied' if live.belief[row, col] == 2 else 'unknown'} cell of the "
                f"planner's {self.config.resolution:g} m map (a cell is free only if all of it is); "
                "give a pose in free space, or use blocked_pose='nearest'"
            )
        if live.graph is None:
            start = (col, row) if not blocked else live.nearest_free_pixel(col, row)
            if start is None:
                raise PlanningInputError("the grid has no free cell at the planner's scale; nothing to plan on yet")
            live.make_graph(start)
            node = 0
        else:
            node = live.nearest_node(col, row)
        here_px = self._anchor_px(live.graph.positions[node])
        arrived = self._node_px is None or bool(np.abs(here_px - self._node_px).max() >= 0.5)
        live.current_node = node  # node numbers change when the graph is rebuilt
        if arrived:
            self._arrive(node)
        graph = live.graph
        # No node observes a frontier (the simulator's frontier rule), once the robot's node has
        # an edge: a first grid too small for any edge is not a finished exploration.
        complete = not graph.utility.any() and graph.degree[node] > 0
        guard = None
        replanned = False
        if complete or graph.degree[node] == 0:
            self._target = None  # done, or no edge leaves the robot's node yet (call again)
        else:
            slot = self._kept_slot(node)
            if slot is None or arrived:
                slot, guard = self._decide()
                replanned = True
            self._target = self._anchor_px(graph.positions[graph.neighbours[node, slot]])
        here = live.to_metres(graph.positions[node])[0]
        if self._target is None:
            path = here[None, :]
            waypoint = None
        else:
            target = live.to_metres(self._target + np.array([live.offset[1], live.offset[0]]))[0]
            path = np.stack([here, target])
            waypoint = (float(target[0]), float(target[1]))
        return WaypointPlan(
            waypoint=waypoint,
            path=path,
            complete=complete,
            node=(float(here[0]), float(here[1])),
            replanned=replanned,
            guard=guard,
            steps=live.steps,
            planning_time_s=time.perf_counter() - started,
        )

    # ------------------------------------------------------------------ internals
    def _anchor_px(self, canvas_px: np.ndarray) -> np.ndarray:
        return np.asarray(canvas_px, dtype=np.float64) - np.array([self._map.offset[1], self._map.offset[0]])

    def _arrive(self, node: int) -> None:
        live = self._map
        here = self._anchor_px(live.graph.positions[node])
        if self._node_px is not None:
            live.travel_distance += float(np.hypot(*(here - self._node_px)))
            live.steps += 1
        live.current_node = node
        live.mark_visited(node)
        self._node_px = here
        if self._kalman is not None:
            if live.steps == 0:
                self._kalman.reset(self._node_px)
            else:
                self._kalman.update(self._node_px)

    def _kept_slot(self, node: int) -> int | None:
        """The slot of the kept waypoint among ``node``'s neighbours, if it is still one."""
        if self._target is None:
            return None
        graph = self._map.graph
        degree = int(graph.degree[node])
        neighbours = graph.neighbours[node, :degree]
        target = self._target + np.array([self._map.offset[1], self._map.offset[0]])
        hit = np.flatnonzero(np.abs(graph.positions[neighbours] - target).max(axis=1) < 0.5)
        return int(hit[0]) if hit.size else None

    def _decide(self) -> tuple[int, str | None]:
        live = self._map
        n, rows = live.graph.num_nodes, self._layout.max_nodes
        if self._bounded and n > rows:
            layout = replace(self._layout, bounded=True)
        else:
            layout = replace(self._layout, max_nodes=max(n, 2))
        obs = build_observation(live, layout)
        shift = np.array([live.offset[1], live.offset[0]], dtype=np.float32)
        obs[keys.NODE_POSITIONS][: int(obs[keys.NODE_COUNT][0])] -= shift  # a frame that stays put when the canvas grows
        obs[keys.ROBOT_POSITION] -= shift
        td = TensorDict({key: torch.from_numpy(value) for key, value in obs.items()}, batch_size=())
        if self._kalman is not None:
            mean, cov = self._kalman.predict_position()
            td.set(keys.KALMAN_MEAN, torch.from_numpy(mean.astype(np.float32)))
            td.set(keys.KALMAN_COVARIANCE, torch.from_numpy(cov.astype(np.float32)))
        before = self._overrides()
        with torch.no_grad():
            td = self.policy(td)
        after = self._overrides()
        guard = None
        if after[1] > before[1]:
            guard = "loop"
        elif after[0] > before[0]:
            guard = "back_and_forth"
        slot = int(td.get(keys.ACTION))
        if not live.valid_slots()[slot]:
            raise RuntimeError(f"planner {self.config.planner!r} chose slot {slot}, which is not a neighbour")
        return slot, guard

    def _overrides(self) -> tuple[int, int]:
        return (
            self.back_and_forth.overrides if self.back_and_forth is not None else 0,
            self.loop_guard.overrides if self.loop_guard is not None else 0,
        )


# ---------------------------------------------------------------------- input parsing
def _finite_pair(value: Any, what: str) -> tuple[float, float]:
    try:
        items = [float(v) for v in value]
    except (TypeError, ValueError):
        raise PlanningInputError(f"{what} must be a pair of numbers (x, y), got {value!r}") from None
    if len(items) != 2 or not all(math.isfinite(v) for v in items):
        raise PlanningInputError(f"{what} must be a pair of finite numbers (x, y), got {value!r}")
    return items[0], items[1]


def parse_pose(pose: Any) -> tuple[float, float]:
    """``(x, y)`` of a pose given as ``(x, y)`` or ``(x, y, yaw)`` (metres).

    Raises:
        PlanningInputError: not two or three finite numbers.
    """
    try:
        values = [float(v) for v in np.asarray(pose, dtype=object).reshape(-1)]
    except (TypeError, ValueError):
        raise PlanningInputError(f"pose must be (x, y) or (x, y, yaw) in metres, got {pose!r}") from None
    if len(values) not in (2, 3):
        raise PlanningInputError(f"pose must be (x, y) or (x, y, yaw) in metres, got {len(values)} values")
    if not all(math.isfinite(v) for v in values):
        raise PlanningInputError(f"pose must be finite, got {tuple(values)}")
    return values[0], values[1]


def parse_grid(grid: Any, resolution: float | None = None, origin: Any = None) -> OccupancyGrid:
    """An :class:`~grate.maps.OccupancyGrid` from any of the accepted grid forms, checked.

    Raises:
        PlanningInputError: wrong type, dtype or shape, an empty or all-unknown grid, a
            resolution ≤ 0, a bad origin, values outside −1 … 100.
    """
    if isinstance(grid, OccupancyGrid):
        data, resolution, origin = grid.data, grid.resolution, grid.origin
    elif hasattr(grid, "info") and hasattr(grid, "data"):  # a nav_msgs/OccupancyGrid message
        info = grid.info
        try:
            width, height = int(info.width), int(info.height)
            resolution = info.resolution
            origin = (info.origin.position.x, info.origin.position.y)
            q = info.origin.orientation
            if abs(float(q.z)) > 1e-6 or abs(float(q.x)) > 1e-6 or abs(float(q.y)) > 1e-6:
                raise PlanningInputError("the grid's origin is rotated; only grids aligned with their frame are supported")
        except AttributeError as err:
            raise PlanningInputError(f"an OccupancyGrid message needs info.width/height/resolution/origin: {err}") from None
        flat = np.asarray(grid.data)
        if flat.size != width * height:
            raise PlanningInputError(f"the message's data has {flat.size} values, but info says {width} x {height}")
        if flat.dtype != np.int8:
            if not np.issubdtype(flat.dtype, np.integer) or flat.size and (flat.min() < -1 or flat.max() > 100):
                raise PlanningInputError(f"the message's data must be int8 occupancy values (-1, 0..100), got {flat.dtype}")
            flat = flat.astype(np.int8)
        data = flat.reshape(height, width)
    elif isinstance(grid, np.ndarray):
        data = grid
        if resolution is None or origin is None:
            raise PlanningInputError("a numpy grid needs resolution= (metres per cell) and origin=(x, y) (metres)")
    else:
        raise PlanningInputError(
            f"grid must be an OccupancyGrid, a nav_msgs/OccupancyGrid-like message or an int8 numpy array, "
            f"got {type(grid).__name__}"
        )
    if data.ndim != 2:
        raise PlanningInputError(f"grid must be 2D (height, width), got shape {data.shape}")
    if data.size == 0:
        raise PlanningInputError(f"the grid is empty (shape {data.shape})")
    if data.dtype != np.int8:
        raise PlanningInputError(
            f"grid must have dtype int8 (ROS OccupancyGrid values: -1 unknown, 0..100), got {data.dtype}"
        )
    if isinstance(resolution, bool) or not isinstance(resolution, numbers.Real) or not math.isfinite(resolution) or resolution <= 0:
        raise PlanningInputError(f"resolution must be a positive number of metres per cell, got {resolution!r}")
    origin = _finite_pair(origin, "origin")
    low, high = int(data.min()), int(data.max())
    if low < -1 or high > 100:
        raise PlanningInputError(f"occupancy values must lie in -1..100, got values from {low} to {high}")
    if high == -1:
        raise PlanningInputError("the grid is all unknown (-1); wait for the first scan before planning")
    return OccupancyGrid(np.ascontiguousarray(data), float(resolution), origin)
