"""The loop a robot runs: occupancy grid and pose in, next exploration waypoint out.

The simulator plays the robot's SLAM here; on a robot, `slam.grid()` is the SLAM node's
OccupancyGrid (or an int8 array with resolution= and origin=) and `pose` the robot's pose.

    python examples/plan_from_grid.py ../shared/maps/ros/depot.yaml 3.0 7.5 [PLANNER]
"""

import sys

from grate.maps import load_map
from grate.planning import SimulatedSlam, WaypointPlanner, WaypointPlannerConfig

path, x, y = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
planner = WaypointPlanner(WaypointPlannerConfig(planner=sys.argv[4] if len(sys.argv) > 4 else "grate"))
slam = SimulatedSlam(load_map(path, start=(x, y)))
pose = (x, y)
for _ in range(1000):
    slam.scan(pose)  # the robot senses where it stands
    plan = planner.plan(slam.grid(), pose)
    if plan.complete:
        break
    print(f"waypoint {planner.steps + 1:3d}: ({plan.waypoint[0]:6.2f}, {plan.waypoint[1]:6.2f}) m  [{1000 * plan.planning_time_s:.0f} ms]")
    pose = plan.waypoint  # the robot drives there
print("exploration complete" if plan.complete else "step cap reached", f"after {planner.steps} waypoints")
