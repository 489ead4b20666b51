"""Tests of the planning API: the closed loop against the simulator, growing grids, poses off
the graph, every planner behind it, the guards, Kalman fusion and every bad input."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from grate import keys
from grate.envs import ExplorationEnvConfig
from grate.envs.observation import ObservationLayout
from grate.evaluation import evaluate_planner
from grate.maps import GridMap, ListMapSet, generate_dungeon, load_map, read_starts
from grate.planners import LookaheadPlanner, LoopGuardConfig, Planner, available_planners, make_planner
from grate.planners.guard import LARGE_MAP_FAR_FRONTIER_PX
from grate.planning import (
    PlanningInputError,
    SimulatedSlam,
    WaypointPlanner,
    WaypointPlannerConfig,
    run_closed_loop,
)
from grate.sim import SimConfig
from grate.sim.graph import InformativeGraph
from grate.transforms import KalmanConfig

ROOT = Path(__file__).resolve().parents[2]
ROS_DIR = ROOT / ".." / "shared" / "maps" / "ros"
STARTS = ROOT / "benchmarks" / "ros_starts.yaml"
NO_GUARDS = {"back_and_forth_guard": False, "loop_guard": LoopGuardConfig(enabled=False)}


def metric(grid_map: GridMap) -> GridMap:
    """A generated map with a metric frame at the planner's scale (0.1 m per pixel)."""
    return GridMap(grid_map.free, grid_map.start, grid_map.name, resolution=0.1, origin=(0.0, 0.0))


@pytest.fixture(scope="module")
def small_map() -> GridMap:
    return metric(generate_dungeon(4, 320, 240))


def api(planner: str = "nearest", **overrides) -> WaypointPlanner:
    return WaypointPlanner(WaypointPlannerConfig(planner=planner, **{**NO_GUARDS, **overrides}))


def simulate(grid_map: GridMap, planner, max_steps: int = 400, kalman: KalmanConfig | None = None):
    env = ExplorationEnvConfig(max_steps=max_steps, sim=SimConfig(done_rule="frontier"), layout=ObservationLayout(max_nodes=600))
    return evaluate_planner(planner, ListMapSet([grid_map]), env, kalman=kalman)[0]


def ros_map(name: str) -> GridMap:
    if not (ROS_DIR / f"{name}.yaml").is_file():
        pytest.skip(f"ROS maps not found at {ROS_DIR}")
    return load_map(ROS_DIR / f"{name}.yaml", start=read_starts(STARTS)[name])


# --- the closed loop reproduces the simulator -------------------------------------------


@pytest.mark.parametrize("planner", ["nearest", "utility"])
def test_closed_loop_on_a_generated_map_reproduces_the_simulator(small_map, planner):
    expected = simulate(small_map, make_planner(planner))
    result = run_closed_loop(api(planner), SimulatedSlam(small_map), max_steps=400)
    assert result.completed and expected.success
    assert result.steps == expected.steps
    assert result.distance_m == pytest.approx(expected.distance_px * 0.1, abs=1e-3)
    assert result.time_s == pytest.approx(expected.time_s, rel=1e-6)


def explore_app(tmp_path, name: str, planner: str, extra=()):
    from hydra import compose, initialize_config_dir

    from grate.cli import evaluate as app

    start = read_starts(STARTS)[name]
    with initialize_config_dir(str(app.CONF_DIR), version_base="1.3"):
        cfg = compose("explore", overrides=[
            f"map={ROS_DIR / (name + '.yaml')}", f"start=[{start[0]},{start[1]}]", f"planner={planner}",
            "env.sim.done_rule=frontier", "gif=false", *extra,
        ])
    return app.run(cfg, out_dir=tmp_path)


@pytest.mark.parametrize("name, planner", [
    ("tb3_sandbox", "nearest"), ("depot", "nearest"), ("depot", "utility"),
    pytest.param("warehouse", "nearest", marks=pytest.mark.slow),
    pytest.param("depot", "grate", marks=pytest.mark.slow),
    pytest.param("warehouse", "grate", marks=pytest.mark.slow),  # ~390 nodes: a bounded view of 320 rows
])
def test_closed_loop_on_a_ros_map_reproduces_grate_explore(tmp_path, name, planner):
    grid_map = ros_map(name)
    summary = explore_app(tmp_path, name, planner)
    options = {}
    if planner == "grate":
        # The learned planner's own loop guard, with the settings the app chose (it adds the
        # far-frontier rule where the map outgrows the policy's view), on both sides; the
        # API's guards stay off. (The policy alone circles until the step cap.)
        options["loop_guard"] = {"enabled": True, **summary["planner_options"]["loop_guard"]}
    result = run_closed_loop(api(planner, planner_options=options), SimulatedSlam(grid_map),
                             max_steps=summary["env"]["max_steps"])
    episode = summary["episodes"][0]
    assert result.completed and episode["completed"]
    assert result.steps == episode["steps"]
    assert result.distance_m == pytest.approx(episode["distance_m"], abs=1e-3)
    assert result.time_s == pytest.approx(episode["time_s"], rel=1e-6)


def test_kalman_fusion_behind_the_api_matches_the_simulator(small_map):
    kalman = KalmanConfig()
    expected = simulate(small_map, make_planner("utility", temperature=0.5), kalman=kalman)
    planner = api("utility", planner_options={"temperature": 0.5}, kalman=True, kalman_filter=kalman)
    result = run_closed_loop(planner, SimulatedSlam(small_map), max_steps=400)
    assert result.completed and result.steps == expected.steps
    assert result.distance_m == pytest.approx(expected.distance_px * 0.1, abs=1e-3)
    with pytest.raises(ValueError, match="temperature"):
        api("nearest", kalman=True)


# --- grids that grow and move ------------------------------------------------------------


def test_a_growing_grid_with_a_moving_origin(small_map):
    full = run_closed_loop(api(), SimulatedSlam(small_map), max_steps=400)
    # Cropped to the known part (+ 2 m), corners on the lattice: the same graph, the same run.
    aligned = run_closed_loop(api(margin_m=40.0), SimulatedSlam(small_map), max_steps=400, crop=20, align=36)
    assert aligned.completed and aligned.steps == full.steps and aligned.distance_m == pytest.approx(full.distance_m)
    # Any crop, and a canvas that must grow (and rebuild its graph) on the way.
    planner = api(margin_m=1.0)
    moved = run_closed_loop(planner, SimulatedSlam(small_map), max_steps=400, crop=7, align=1)
    assert moved.completed and planner.episode.rebuilds > 0
    assert moved.explored_fraction > 0.95 and 0.4 < moved.distance_m / full.distance_m < 2.0


def test_a_known_cell_that_changes_rebuilds_the_graph(small_map):
    slam = SimulatedSlam(small_map)
    planner = api()
    pose = small_map.to_metres(*small_map.start)
    slam.scan(pose)
    plan = planner.plan(slam.grid(), pose)
    live = planner.episode
    graph = live.graph
    # Wall up the middle of the robot's first edge: a free cell turns occupied.
    a, b = graph.positions[live.current_node], graph.positions[graph.neighbours[live.current_node, 0]]
    mid_col, mid_row = (a + b) // 2 - np.array([live.offset[1], live.offset[0]])
    grid = slam.grid()
    grid.data[grid.height - 1 - mid_row, mid_col] = 100
    assert planner.plan(grid, pose).waypoint is not None and live.rebuilds == 1
    fresh = InformativeGraph(live.shape, tuple(live.graph.positions[0]), live.config.graph)
    h, w = live.shape
    fresh.update(live.belief, live.frontier_mask, (0, 0, w - 1, h - 1))
    assert np.array_equal(fresh.edges(), live.graph.edges())
    assert plan.waypoint is not None


# --- poses --------------------------------------------------------------------------------


def test_a_pose_between_nodes_keeps_the_waypoint(small_map):
    slam = SimulatedSlam(small_map)
    planner = api()
    start = small_map.to_metres(*small_map.start)
    slam.scan(start)
    first = planner.plan(slam.grid(), start)
    assert first.replanned and first.steps == 0 and first.path.shape == (2, 2)
    wx, wy = first.waypoint
    on_the_way = (start[0] + 0.3 * (wx - start[0]), start[1] + 0.3 * (wy - start[1]))
    again = planner.plan(slam.grid(), on_the_way)
    assert not again.replanned and again.waypoint == first.waypoint and again.node == first.node
    arrived = planner.plan(slam.grid(), (wx + 0.04, wy - 0.03))
    assert arrived.replanned and arrived.steps == 1 and arrived.node == pytest.approx(first.waypoint)


def test_a_pose_in_a_wall_or_in_unknown_space(small_map):
    slam = SimulatedSlam(small_map)
    start = small_map.to_metres(*small_map.start)
    slam.scan(start)
    grid = slam.grid()
    wall = next((x, y) for x, y in np.argwhere(slam.belief.T == 2))  # a sensed wall pixel
    wall_m = small_map.to_metres(int(wall[0]), int(wall[1]))
    strict = api(blocked_pose="error")
    with pytest.raises(PlanningInputError, match="occupied cell"):
        strict.plan(grid, wall_m)
    assert strict.plan(grid, start).waypoint is not None  # still usable
    with pytest.raises(PlanningInputError, match="occupied cell"):
        strict.plan(grid, wall_m)
    lenient = api()
    first = lenient.plan(grid, wall_m)  # node 0 on the nearest free cell
    assert first.waypoint is not None
    assert math.dist(first.node, wall_m) < 0.5


def test_a_first_grid_too_small_for_an_edge_is_not_complete():
    grid = np.full((100, 100), -1, dtype=np.int8)
    grid[40:45, 40:45] = 0  # half a metre of free space, no lattice node in it
    planner = api()
    first = planner.plan(grid, (4.25, 4.25), resolution=0.1, origin=(0.0, 0.0))
    assert first.waypoint is None and not first.complete
    grid[20:80, 20:60] = 0  # a scan later: free space, unknown beyond x = 6 m
    second = planner.plan(grid, (4.25, 4.25), resolution=0.1, origin=(0.0, 0.0))
    assert second.waypoint is not None and not second.complete


# --- bad input ----------------------------------------------------------------------------


def _good(small_map):
    slam = SimulatedSlam(small_map)
    start = small_map.to_metres(*small_map.start)
    slam.scan(start)
    return slam.grid(), start


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda g, p: (g, (float("nan"), p[1]), {}), "finite"),
        (lambda g, p: (g, (p[0], float("inf")), {}), "finite"),
        (lambda g, p: (g, (1.0,), {}), r"\(x, y\)"),
        (lambda g, p: (g, (-5.0, p[1]), {}), "outside the grid"),
        (lambda g, p: (g.data.astype(np.float32), p, {"resolution": 0.1, "origin": g.origin}), "int8"),
        (lambda g, p: (g.data[None], p, {"resolution": 0.1, "origin": g.origin}), "2D"),
        (lambda g, p: (g.data[:0], p, {"resolution": 0.1, "origin": g.origin}), "empty"),
        (lambda g, p: (np.full_like(g.data, -1), p, {"resolution": 0.1, "origin": g.origin}), "all unknown"),
        (lambda g, p: (g.data, p, {"resolution": 0.0, "origin": g.origin}), "resolution"),
        (lambda g, p: (g.data, p, {"resolution": -0.1, "origin": g.origin}), "resolution"),
        (lambda g, p: (g.data, p, {"resolution": float("nan"), "origin": g.origin}), "resolution"),
        (lambda g, p: (g.data, p, {"resolution": 0.1, "origin": (0.0, "a")}), "origin"),
        (lambda g, p: (g.data, p, {}), "resolution="),
        (lambda g, p: (np.where(g.data == 100, 101, g.data).astype(np.int16).astype(np.int8), p,
                       {"resolution": 0.1, "origin": g.origin}), "-1..100"),
        (lambda g, p: (g.data.tolist(), p, {}), "grid must be"),
    ],
)
def test_bad_input_is_one_clear_error_and_the_planner_stays_usable(small_map, make, words):
    grid, pose = _good(small_map)
    planner = api()
    bad_grid, bad_pose, kwargs = make(grid, pose)
    with pytest.raises(PlanningInputError, match=words):
        planner.plan(bad_grid, bad_pose, **kwargs)
    expected = api().plan(grid, pose)
    got = planner.plan(grid, pose)
    assert got.waypoint == expected.waypoint and got.complete == expected.complete


def test_a_ros_message_shaped_grid(small_map):
    grid, pose = _good(small_map)
    info = SimpleNamespace(
        width=grid.width, height=grid.height, resolution=grid.resolution,
        origin=SimpleNamespace(position=SimpleNamespace(x=grid.origin[0], y=grid.origin[1], z=0.0),
                               orientation=SimpleNamespace(x=0.0, y=0.0, z=0.0, w=1.0)),
    )
    message = SimpleNamespace(info=info, data=grid.data.reshape(-1).tolist())
    assert api().plan(message, (*pose, 0.3)).waypoint == api().plan(grid.data, pose, resolution=0.1, origin=grid.origin).waypoint
    info.origin.orientation.z = 0.5
    with pytest.raises(PlanningInputError, match="rotated"):
        api().plan(message, pose)


# --- every planner ------------------------------------------------------------------------


LEARNED = ("grate", "ariadne")  # a network forward per decision: seconds on a busy CPU
PRIVILEGED = ("oracle", "rollout")  # they read the ground truth


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.slow) if n in LEARNED else n for n in available_planners() if n not in PRIVILEGED
])
def test_every_planner_works_behind_it(small_map, name):
    planner = api(name, back_and_forth_guard=True, loop_guard=LoopGuardConfig(enabled=True))
    result = run_closed_loop(planner, SimulatedSlam(small_map), max_steps=4 if name in LEARNED else 12)
    assert result.steps >= 1 and np.isfinite(result.path).all()


@pytest.mark.slow
def test_the_lookahead_weighing_a_policy_works_behind_it(small_map):
    planner = api("lookahead", planner_options={"policy": "grate", "candidates": 3},
                  loop_guard=LoopGuardConfig(enabled=True))
    assert isinstance(planner.planner, LookaheadPlanner)  # the API's own loop guard, not the planner's
    result = run_closed_loop(planner, SimulatedSlam(small_map), max_steps=4)
    assert result.steps >= 1 and np.isfinite(result.path).all()


@pytest.mark.parametrize("name", PRIVILEGED)
def test_the_privileged_planners_are_refused(name):
    with pytest.raises(ValueError, match="ground truth"):
        api(name)


# --- guards -------------------------------------------------------------------------------


class PingPong(Planner):
    """Always slot 0, the nearest neighbour: on the lattice it shuttles between two nodes."""

    in_keys = [keys.ACTION_MASK]
    out_keys = [keys.ACTION, keys.PROBS]

    def forward(self, td):
        mask = td.get(keys.ACTION_MASK)
        td.set(keys.ACTION, torch.zeros(td.batch_size, dtype=torch.int64))
        probs = mask.float() * torch.linspace(1.0, 0.5, mask.shape[-1])
        td.set(keys.PROBS, probs / probs.sum(-1, keepdim=True))
        return td


def _shuttles(path: np.ndarray) -> int:
    """Second reversals in a row: A, B, A, B."""
    same = lambda i, j: np.allclose(path[i], path[j])  # noqa: E731
    return sum(same(i, i + 2) and same(i + 1, i + 3) for i in range(len(path) - 3))


def guarded(back_and_forth: bool, loop: bool) -> WaypointPlanner:
    cfg = WaypointPlannerConfig(planner="nearest", back_and_forth_guard=back_and_forth,
                                loop_guard=LoopGuardConfig(enabled=loop, window=8, max_visits=2, hold=4))
    return WaypointPlanner(cfg, planner=PingPong())


def test_without_guards_the_ping_pong_planner_never_finishes(small_map):
    result = run_closed_loop(guarded(False, False), SimulatedSlam(small_map), max_steps=60)
    assert not result.completed and _shuttles(result.path) > 50


def test_the_back_and_forth_guard_stops_the_shuttle(small_map):
    planner = guarded(True, False)
    result = run_closed_loop(planner, SimulatedSlam(small_map), max_steps=60)
    assert planner.back_and_forth.overrides > 0 and _shuttles(result.path) == 0


def test_the_loop_fallback_finishes_the_exploration(small_map):
    planner = guarded(False, True)
    result = run_closed_loop(planner, SimulatedSlam(small_map), max_steps=400)
    assert result.completed and planner.loop_guard.overrides > 0


@pytest.mark.parametrize("far_frontier_px", [None, 150.0])
def test_a_learned_planner_behind_the_api_sees_the_bounded_view_of_the_env(small_map, far_frontier_px):
    # A padding smaller than the map's graph: both sides show the policy the same bounded view.
    layout = ObservationLayout(max_nodes=48, bounded=True)
    guard = {"enabled": True, "far_frontier_px": far_frontier_px}
    env = ExplorationEnvConfig(max_steps=300, sim=SimConfig(done_rule="frontier"), layout=layout)
    expected = evaluate_planner(make_planner("grate", loop_guard=guard), ListMapSet([small_map]), env)[0]
    planner = api("grate", layout=layout, planner_options={"loop_guard": guard})
    result = run_closed_loop(planner, SimulatedSlam(small_map), max_steps=300)
    assert expected.success and result.completed
    assert result.steps == expected.steps
    assert result.distance_m == pytest.approx(expected.distance_px * 0.1, abs=1e-3)


def test_the_api_guards_a_policy_on_maps_that_outgrow_its_view_as_the_apps_do():
    # A live map can outgrow the policy's view at any time: the API's default guard carries
    # the rule the evaluation apps add on large maps.
    planner = WaypointPlanner(WaypointPlannerConfig(planner="grate"))
    assert planner.loop_guard is not None
    assert planner.loop_guard.config.far_frontier_px == LARGE_MAP_FAR_FRONTIER_PX
