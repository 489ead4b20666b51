"""The simulator playing the robot's SLAM, for offline closed-loop runs of the planning API.

:class:`SimulatedSlam` holds a ground truth with a metric frame (a map_server map through
:func:`~grate.maps.ros.ground_truth`, at any resolution), casts the simulator's LiDAR
(:func:`grate.sim.belief.sense`) from the robot's pose and publishes its belief as an
:class:`~grate.maps.OccupancyGrid` (``0`` free, ``100`` occupied, ``-1`` unknown) — the whole
map, or cropped to the known part as a SLAM map that grows and moves its origin.
:func:`run_closed_loop` then drives a :class:`~grate.planning.WaypointPlanner`: grid and pose
in, robot moved to the waypoint, sense, repeat until the planner says exploration is complete.

At the planner's own scale (0.1 m) the belief is the simulator's to the pixel, so the run
reproduces ``grate-explore`` on the same map and start (same graph, same decisions, same
path) under the ``frontier`` done rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from grate.maps.grid_map import GridMap
from grate.maps.occupancy import OccupancyGrid
from grate.sim.belief import new_belief, sense
from grate.sim.kinematics import KinematicsConfig, trajectory_time

__all__ = ["ClosedLoopResult", "SimulatedSlam", "run_closed_loop"]

#: The simulator's sensor: 80 px at 0.1 m per pixel.
SENSOR_RANGE_M = 8.0
# Belief code (unknown 0, free 1, occupied 2) -> OccupancyGrid value.
_CODE_TO_VALUE = np.array([-1, 0, 100], dtype=np.int8)
#: Its rays: 720 over 360°, about 0.7 px apart at full range.
_RAY_SPACING_PX = 2.0 * math.pi * 80.0 / 720


class SimulatedSlam:
    """Ground truth, LiDAR and belief; the belief is published as an occupancy grid.

    Args:
        grid_map: the ground truth; it needs a metric frame (``resolution``, ``origin``).
        sensor_range_m: LiDAR range in metres.
        n_rays: rays per scan; default: as many as keep the simulator's ray spacing at full
            range (720 at 0.1 m per pixel, more at finer resolutions).

    Raises:
        ValueError: the map has no metric frame.
    """

    def __init__(self, grid_map: GridMap, sensor_range_m: float = SENSOR_RANGE_M, n_rays: int | None = None):
        if not grid_map.is_metric:
            raise ValueError(f"map {grid_map.name!r} has no metric frame; load a map_server map (grate.maps.load_map)")
        self.map = grid_map
        self.range_px = round(sensor_range_m / grid_map.resolution, 9)
        self.n_rays = int(n_rays) if n_rays is not None else max(720, math.ceil(2 * math.pi * self.range_px / _RAY_SPACING_PX))
        self.belief = new_belief(grid_map.free.shape)
        self.seen_free = 0
        self._free_total = int(grid_map.free.sum())

    @property
    def explored_fraction(self) -> float:
        """Fraction of the ground truth's free cells seen so far."""
        return self.seen_free / self._free_total

    def scan(self, pose: tuple[float, float]) -> None:
        """Sense from map-frame ``pose`` ``(x, y)`` metres.

        Raises:
            ValueError: the pose is not on a free cell of the ground truth.
        """
        col, row = self.map.to_pixel(float(pose[0]), float(pose[1]))
        h, w = self.map.free.shape
        if not (0 <= col < w and 0 <= row < h) or not self.map.free[row, col]:
            raise ValueError(f"pose ({pose[0]:g}, {pose[1]:g}) m is not on free ground of map {self.map.name!r}")
        new_free, *_ = sense(self.map.free, self.belief, col, row, self.range_px, self.n_rays)
        self.seen_free += int(new_free)

    def grid(self, crop: int | None = None, align: int = 1) -> OccupancyGrid:
        """The belief as an occupancy grid (``OccupancyGrid`` orientation, the map's frame).

        Args:
            crop: None publishes the whole map; an integer crops it to the bounding box of the
                known cells grown by ``crop`` cells (clipped to the map), as SLAM maps grow.
            align: the crop's corners are moved out to multiples of ``align`` cells from the
                map's top-left corner.
        """
        values = _CODE_TO_VALUE[self.belief]
        h, w = values.shape
        res = float(self.map.resolution)
        ox, oy = self.map.origin
        if crop is None:
            return OccupancyGrid(np.ascontiguousarray(values[::-1]), res, (ox, oy), name=self.map.name)
        rows = np.flatnonzero((values >= 0).any(axis=1))
        cols = np.flatnonzero((values >= 0).any(axis=0))
        r0, r1 = max(rows[0] - crop, 0), min(rows[-1] + 1 + crop, h)
        c0, c1 = max(cols[0] - crop, 0), min(cols[-1] + 1 + crop, w)
        r0, c0 = (r0 // align) * align, (c0 // align) * align
        r1, c1 = min(-(-r1 // align) * align, h), min(-(-c1 // align) * align, w)
        data = np.ascontiguousarray(values[r0:r1, c0:c1][::-1])
        return OccupancyGrid(data, res, (ox + c0 * res, oy + (h - r1) * res), name=self.map.name)


@dataclass(frozen=True)
class ClosedLoopResult:
    """What a closed-loop run measured.

    Args:
        completed: the planner reported exploration complete before the step cap.
        steps: waypoints driven to.
        distance_m: path length in metres.
        time_s: travel time of the path under the kinematic model.
        explored_fraction: fraction of the ground truth's free cells seen.
        path: ``(T, 2)`` metres: the start and every waypoint.
        call_times_s: wall time of every planner call.
    """

    completed: bool
    steps: int
    distance_m: float
    time_s: float
    explored_fraction: float
    path: np.ndarray = field(repr=False)
    call_times_s: np.ndarray = field(repr=False)


def run_closed_loop(
    planner,
    slam: SimulatedSlam,
    *,
    start: tuple[float, float] | None = None,
    max_steps: int = 1000,
    crop: int | None = None,
    align: int = 1,
    kinematics: KinematicsConfig | None = None,
) -> ClosedLoopResult:
    """Explore ``slam``'s map with ``planner`` (a :class:`~grate.planning.WaypointPlanner`).

    Args:
        planner: the planning API object (reset it first for a fresh run).
        slam: the simulated SLAM (a fresh one: its belief is the run's).
        start: the start in metres (default: the map's start).
        max_steps: cap on the waypoints driven to.
        crop, align: how the grid is published (see :meth:`SimulatedSlam.grid`).
        kinematics: robot limits of the time model (its scale is ignored: the path is in metres).

    Returns:
        A :class:`ClosedLoopResult`.
    """
    pose = start if start is not None else slam.map.to_metres(*slam.map.start)
    pose = (float(pose[0]), float(pose[1]))
    slam.scan(pose)
    path = [pose]
    times = []
    completed = False
    for step in range(max_steps + 1):
        plan = planner.plan(slam.grid(crop, align), pose)
        times.append(plan.planning_time_s)
        if plan.complete:
            completed = True
            break
        if step == max_steps:
            break
        pose = plan.waypoint
        slam.scan(pose)
        path.append(pose)
    points = np.asarray(path, dtype=np.float64)
    timing = trajectory_time(points, replace(kinematics or KinematicsConfig(), resolution_m_per_px=1.0))
    return ClosedLoopResult(
        completed=completed,
        steps=len(path) - 1,
        distance_m=float(timing.distance_m),
        time_s=float(timing.time_s),
        explored_fraction=slam.explored_fraction,
        path=points,
        call_times_s=np.asarray(times),
    )
