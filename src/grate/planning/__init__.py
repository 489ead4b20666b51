"""The planning API for a robot: ``WaypointPlanner.plan(occupancy grid, pose) → waypoint``.

* :class:`WaypointPlanner` — called in a loop with the SLAM occupancy grid (ROS
  ``OccupancyGrid`` convention or numpy) and the robot pose in metres; returns the next
  waypoint in metres, the graph path to it and whether exploration is complete. Every planner
  of the package works behind it, with optional Kalman fusion, a back-and-forth guard and the
  loop fallback to the nearest frontier.
* :class:`SimulatedSlam` and :func:`run_closed_loop` — the simulator playing the SLAM: it
  feeds its belief as an occupancy grid and moves the robot to each returned waypoint.

No ROS installation is needed; nothing here imports ``rclpy``.
"""

from grate.planning.closed_loop import ClosedLoopResult, SimulatedSlam, run_closed_loop
from grate.planning.guards import BackAndForthGuard
from grate.planning.live_map import LiveMap
from grate.planning.waypoint_planner import (
    PlanningInputError,
    WaypointPlan,
    WaypointPlanner,
    WaypointPlannerConfig,
    parse_grid,
    parse_pose,
)

__all__ = [
    "BackAndForthGuard",
    "ClosedLoopResult",
    "LiveMap",
    "PlanningInputError",
    "SimulatedSlam",
    "WaypointPlan",
    "WaypointPlanner",
    "WaypointPlannerConfig",
    "parse_grid",
    "parse_pose",
    "run_closed_loop",
]
