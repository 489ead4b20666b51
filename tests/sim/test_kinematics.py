import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from grate.sim.kinematics import KinematicsConfig, KinematicsResult, trajectory_time

# Round numbers so the hand formulas stay readable: 1 px = 0.1 m, v_max = 2 m/s, a = 1 m/s^2.
CFG = KinematicsConfig(
    resolution_m_per_px=0.1,
    max_speed_mps=2.0,
    max_accel_mps2=1.0,
    max_yaw_rate_radps=1.5,
    turn_in_place_deg=60.0,
)


def rest_to_rest_time(length_m: float, v_max: float = 2.0, accel: float = 1.0) -> float:
    """Hand formula: one straight segment from rest to rest."""
    if length_m >= v_max**2 / accel:  # trapezoid: reach v_max, cruise, brake
        return length_m / v_max + v_max / accel
    return 2.0 * math.sqrt(length_m / accel)  # triangle


def test_defaults_are_documented_values():
    cfg = KinematicsConfig()
    assert cfg.resolution_m_per_px == 0.1
    assert cfg.max_speed_mps == 2.0
    assert cfg.max_accel_mps2 == 1.0
    assert cfg.max_yaw_rate_radps == 1.5
    assert cfg.turn_in_place_deg == 60.0
    assert trajectory_time(np.array([[0.0, 0.0], [100.0, 0.0]])).time_s == pytest.approx(7.0)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"resolution_m_per_px": 0.0},
        {"max_speed_mps": -1.0},
        {"max_accel_mps2": float("nan")},
        {"max_yaw_rate_radps": float("inf")},
        {"turn_in_place_deg": 180.0},
        {"turn_in_place_deg": -1.0},
    ],
)
def test_config_rejects_bad_values(kwargs):
    with pytest.raises(ValueError):
        KinematicsConfig(**kwargs)


def test_rejects_bad_waypoints():
    with pytest.raises(ValueError):
        trajectory_time(np.zeros((3, 3)), CFG)
    with pytest.raises(ValueError):
        trajectory_time(np.array([[0.0, 0.0], [np.nan, 1.0]]), CFG)


@pytest.mark.parametrize(
    "points", [np.zeros((0, 2)), np.array([]), np.array([[5.0, 7.0]]), np.array([[5.0, 7.0]] * 4)]
)
def test_empty_single_and_stationary_paths_take_no_time(points):
    result = trajectory_time(points, CFG)
    assert isinstance(result, KinematicsResult)
    assert result.time_s == 0.0
    assert result.distance_m == result.distance_px == 0.0
    assert result.mean_velocity_mps == 0.0
    assert result.mean_heading_change_deg == 0.0
    assert result.turn_count == 0
    assert result.arrival_times_s.shape == (len(points),)
    assert not result.arrival_times_s.any()


def test_straight_short_segment_is_triangular():
    # 10 px = 1 m < v_max^2 / a = 4 m: peak speed sqrt(a L) = 1 m/s, t = 2 sqrt(L / a) = 2 s.
    result = trajectory_time(np.array([[0.0, 0.0], [6.0, 8.0]]), CFG)
    assert result.time_s == pytest.approx(2.0, rel=1e-12)
    assert result.distance_px == pytest.approx(10.0)
    assert result.distance_m == pytest.approx(1.0)
    assert result.mean_velocity_mps == pytest.approx(0.5)
    assert result.turn_count == 0
    assert result.mean_heading_change_deg == 0.0


def test_straight_long_segment_is_trapezoidal():
    # 100 px = 10 m: 2 s / 2 m accelerating, 6 m cruising at 2 m/s (3 s), 2 s / 2 m braking.
    result = trajectory_time(np.array([[10.0, 20.0], [110.0, 20.0]]), CFG)
    assert result.time_s == pytest.approx(2.0 + 3.0 + 2.0, rel=1e-12)
    assert result.arrival_times_s == pytest.approx([0.0, 7.0])


def test_exactly_reaching_top_speed():
    # 40 px = 4 m = v_max^2 / a: the triangle just touches v_max, t = 4 s either way.
    assert trajectory_time(np.array([[0.0, 0.0], [0.0, 40.0]]), CFG).time_s == pytest.approx(4.0, rel=1e-12)


@pytest.mark.parametrize("length_px", [3.0, 25.0, 40.0, 100.0, 333.0])
def test_collinear_waypoints_cost_nothing(length_px):
    rng = np.random.default_rng(int(length_px))
    direction = np.array([0.6, -0.8])
    cuts = np.sort(rng.uniform(0.0, length_px, size=7))
    fractions = np.concatenate(([0.0], cuts, [length_px]))
    split = 5.0 + fractions[:, None] * direction
    whole = trajectory_time(split[[0, -1]], CFG)
    pieces = trajectory_time(split, CFG)
    assert pieces.time_s == pytest.approx(whole.time_s, rel=1e-12)
    assert pieces.time_s == pytest.approx(rest_to_rest_time(length_px * 0.1), rel=1e-12)
    assert pieces.distance_px == pytest.approx(length_px)
    assert pieces.turn_count == 0
    assert pieces.mean_heading_change_deg == pytest.approx(0.0, abs=1e-6)
    assert np.all(np.diff(pieces.arrival_times_s) > 0)


def test_repeated_waypoints_are_skipped():
    path = np.array([[0.0, 0.0], [50.0, 0.0], [50.0, 50.0]])
    with_repeats = np.array([[0.0, 0.0], [0.0, 0.0], [50.0, 0.0], [50.0, 0.0], [50.0, 0.0], [50.0, 50.0]])
    clean, repeated = trajectory_time(path, CFG), trajectory_time(with_repeats, CFG)
    assert repeated.time_s == pytest.approx(clean.time_s, rel=1e-12)
    assert repeated.turn_count == clean.turn_count == 1
    assert repeated.mean_heading_change_deg == pytest.approx(clean.mean_heading_change_deg)
    times = repeated.arrival_times_s
    assert times[0] == times[1] == 0.0
    assert times[2] == times[3] == times[4] == pytest.approx(clean.arrival_times_s[1])
    assert times[5] == pytest.approx(clean.time_s)


def test_right_angle_stops_and_turns_in_place():
    # 90 deg > 60 deg: two independent rest-to-rest segments plus a quarter turn at 1.5 rad/s.
    path = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 20.0]])
    result = trajectory_time(path, CFG)
    turn = (math.pi / 2) / 1.5
    expected = rest_to_rest_time(10.0) + turn + rest_to_rest_time(2.0)
    assert result.time_s == pytest.approx(expected, rel=1e-12)
    assert result.turn_count == 1
    assert result.turn_time_s == pytest.approx(turn)
    assert result.mean_heading_change_deg == pytest.approx(90.0)
    # The robot arrives at the corner after the first segment, leaves after the turn.
    assert result.arrival_times_s[1] == pytest.approx(rest_to_rest_time(10.0))


def test_gentle_corner_is_taken_at_the_corner_speed():
    # 45 deg <= 60 deg: pass the corner at v_c = v_max cos(22.5 deg), no stop, no turn time.
    v_max, accel = 2.0, 1.0
    v_c = v_max * math.cos(math.radians(22.5))
    length_m = 10.0
    d = 100.0 / math.sqrt(2.0)
    path = np.array([[0.0, 0.0], [100.0, 0.0], [100.0 + d, d]])
    # Segment: 0 -> v_max -> cruise -> v_c (first) and v_c -> v_max -> cruise -> 0 (second).
    ramp_m = v_max**2 / (2 * accel) + (v_max**2 - v_c**2) / (2 * accel)
    segment = v_max / accel + (v_max - v_c) / accel + (length_m - ramp_m) / v_max
    result = trajectory_time(path, CFG)
    assert result.time_s == pytest.approx(2 * segment, rel=1e-12)
    assert result.turn_count == 0
    assert result.turn_time_s == 0.0
    assert result.mean_heading_change_deg == pytest.approx(45.0)
    assert CFG.corner_speed(math.radians(45.0)) == pytest.approx(v_c)
    # Faster than stopping at the corner, slower than a straight line of the same length.
    assert result.time_s < 2 * rest_to_rest_time(length_m)
    assert result.time_s > rest_to_rest_time(2 * length_m)


def test_corner_too_close_to_brake_for_is_limited_by_acceleration():
    # A 30-deg corner after 1 m: the robot only reaches sqrt(2 a L) ~ 1.41 m/s < v_c ~ 1.93 m/s
    # accelerating, and the final 1 m braking caps it the same way: two halves of a 2-m triangle.
    d = 10.0
    path = np.array([[0.0, 0.0], [d, 0.0], [d + d * math.cos(math.radians(30)), d * math.sin(math.radians(30))]])
    assert trajectory_time(path, CFG).time_s == pytest.approx(rest_to_rest_time(2.0), rel=1e-12)


def test_corner_speed_rule_and_threshold():
    assert CFG.corner_speed(0.0) == pytest.approx(2.0)
    assert CFG.corner_speed(math.radians(60.0)) == pytest.approx(2.0 * math.cos(math.radians(30.0)))
    assert CFG.corner_speed(math.radians(60.5)) == 0.0
    assert CFG.corner_speed(math.pi) == 0.0
    assert CFG.corner_speed(np.array([0.0, math.pi])).shape == (2,)


def test_u_turn_is_an_in_place_half_turn():
    path = np.array([[0.0, 0.0], [30.0, 0.0], [0.0, 0.0]])
    result = trajectory_time(path, CFG)
    turn = math.pi / 1.5
    assert result.time_s == pytest.approx(2 * rest_to_rest_time(3.0) + turn, rel=1e-12)
    assert result.turn_count == 1
    assert result.turn_time_s == pytest.approx(turn)
    assert result.mean_heading_change_deg == pytest.approx(180.0)
    assert result.distance_px == pytest.approx(60.0)


def test_initial_heading_adds_an_in_place_turn():
    path = np.array([[0.0, 0.0], [100.0, 0.0]])
    assert trajectory_time(path, CFG, initial_heading_rad=0.0).time_s == pytest.approx(7.0)
    assert trajectory_time(path, CFG, initial_heading_rad=2 * math.pi).turn_count == 0
    result = trajectory_time(path, CFG, initial_heading_rad=-math.pi / 2)  # facing -y
    assert result.time_s == pytest.approx(7.0 + (math.pi / 2) / 1.5)
    assert result.turn_count == 1
    assert result.arrival_times_s[0] == 0.0
    # The initial turn is not a heading change between segments.
    assert result.mean_heading_change_deg == 0.0


def test_time_increases_with_straight_length():
    lengths = np.linspace(1, 300, 60)
    times = [trajectory_time(np.array([[0.0, 0.0], [length, 0.0]]), CFG).time_s for length in lengths]
    assert np.all(np.diff(times) > 0)


def test_scale_changes_distance_and_time_consistently():
    path = np.array([[0.0, 0.0], [80.0, 0.0], [120.0, 40.0], [120.0, 100.0]])
    coarse = trajectory_time(path, KinematicsConfig(resolution_m_per_px=0.2))
    fine = trajectory_time(path * 2, KinematicsConfig(resolution_m_per_px=0.1))
    assert coarse.time_s == pytest.approx(fine.time_s, rel=1e-12)
    assert coarse.distance_m == pytest.approx(fine.distance_m)
    assert coarse.distance_px == pytest.approx(fine.distance_px / 2)


paths = st.integers(min_value=0, max_value=40).flatmap(
    lambda n: arrays(np.float64, (n, 2), elements=st.floats(min_value=0.0, max_value=640.0, allow_nan=False))
)
grid_paths = st.lists(st.tuples(st.integers(0, 20), st.integers(0, 15)), min_size=0, max_size=40).map(
    lambda pts: np.array(pts, dtype=np.float64).reshape(-1, 2) * 32.0
)


@settings(max_examples=150, deadline=None)
@given(st.one_of(paths, grid_paths))
def test_mean_velocity_never_exceeds_top_speed(path):
    result = trajectory_time(path, CFG)
    assert result.mean_velocity_mps <= CFG.max_speed_mps * (1 + 1e-12)
    assert result.time_s >= result.distance_m / CFG.max_speed_mps * (1 - 1e-12)
    # Never slower than stopping at every waypoint and turning every corner in place.
    steps = np.diff(path, axis=0) if len(path) > 1 else np.zeros((0, 2))
    upper = sum(rest_to_rest_time(float(np.hypot(*s)) * 0.1) for s in steps)
    upper += math.pi / 1.5 * max(len(path) - 2, 0)
    assert result.time_s <= upper * (1 + 1e-9) + 1e-12
    times = result.arrival_times_s
    assert times.shape == (len(path),)
    assert np.all(np.diff(times) >= 0)
    if len(path):
        assert times[-1] == pytest.approx(result.time_s)
    assert 0.0 <= result.mean_heading_change_deg <= 180.0
    assert 0.0 <= result.turn_time_s <= result.time_s + 1e-12


@settings(max_examples=150, deadline=None)
@given(st.one_of(paths, grid_paths), st.floats(min_value=1.0, max_value=4.0))
def test_time_monotone_in_path_length(path, factor):
    base = trajectory_time(path, CFG).time_s
    # Stretching the same path never makes it faster ...
    assert trajectory_time(path * factor, CFG).time_s >= base * (1 - 1e-12)
    # ... and neither does driving on from its end.
    if len(path) >= 2:
        assert trajectory_time(path[:-1], CFG).time_s <= base * (1 + 1e-12) + 1e-12
