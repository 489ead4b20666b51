"""Kinematic time model: how long a differential-drive robot takes to drive a waypoint path.

The planners and the simulator measure paths in pixels. This module turns an executed
waypoint sequence (the robot's path through graph nodes, an ``(T, 2)`` array of pixel
positions) into a travel time for a differential-drive robot with bounded speed,
acceleration and yaw rate, so that exploration can also be compared in seconds.

Model
-----
1. **Units.** Pixels are converted to metres with
   :attr:`KinematicsConfig.resolution_m_per_px`.
2. **Path cleaning.** Consecutive repeated waypoints (zero-length segments, shorter than
   ``1e-9`` px) are dropped; they add neither time, distance nor heading changes. What is
   left is a polyline of ``N`` distinct points and ``N - 1`` straight segments.
3. **Start and end.** The robot starts at rest, already facing its first segment: the
   initial turn is *not* counted, unless :func:`trajectory_time` is given an
   ``initial_heading_rad``, in which case the robot first turns in place from that heading
   onto the first segment (rule 5). The robot ends at rest at the last waypoint; its final
   heading is irrelevant (no final turn).
4. **Heading change** at an interior waypoint is the unsigned angle
   ``|dtheta|`` in ``[0, pi]`` between the incoming and the outgoing segment directions.
5. **Sharp corners: stop and turn in place.** If ``|dtheta|`` is larger than
   :attr:`KinematicsConfig.turn_in_place_deg`, the robot must be at rest at that waypoint
   and rotates on the spot at the yaw-rate limit, which takes
   ``|dtheta| / max_yaw_rate_radps`` seconds (constant yaw rate; angular acceleration is
   not modelled). A U-turn is such a turn of ``pi``.
6. **Gentle corners: slow down.** Otherwise the robot takes the corner on the move,
   at no extra time but at a speed of at most::

       v_corner = max_speed_mps * cos(dtheta / 2)

   which is ``max_speed_mps`` for a straight continuation (collinear waypoints cost
   nothing) and falls smoothly to 0 as the corner approaches a reversal. ``cos(dtheta/2)``
   is the fraction of the velocity that lies along the corner's bisector, i.e. the part
   of the motion the incoming and the outgoing direction have in common.
7. **Straight segments** are driven with the time-optimal velocity profile under
   ``|a| <= max_accel_mps2`` and ``v <= max_speed_mps``: accelerate, cruise if the top
   speed is reached, decelerate (trapezoidal, or triangular on short segments). The
   speed at each waypoint is the largest one that respects every waypoint's limit
   (0 at the ends and at in-place turns, ``v_corner`` elsewhere) *and* can be reached and
   left under the acceleration limit. This is the usual forward-backward pass::

       forward:   v_j^2 <= v_{j-1}^2 + 2 a L_{j-1}
       backward:  v_j^2 <= v_{j+1}^2 + 2 a L_j

   computed here in closed form with cumulative minima
   (``v_j^2 = min_k (c_k^2 + 2 a |S_j - S_k|)``, ``c_k`` the waypoint limits and ``S`` the
   distance along the path), which is exactly the two-pass result. A segment of length
   ``L`` with end speeds ``v0, v1`` then peaks at
   ``vp = min(v_max, sqrt(a L + (v0^2 + v1^2) / 2))`` and takes::

       t = (vp - v0) / a + (vp - v1) / a + (L - (2 vp^2 - v0^2 - v1^2) / (2 a)) / vp

The total time is the sum of the segment times and the in-place turn times. Because the
profile is the time-optimal one along the polyline, splitting a straight segment into
collinear pieces does not change the time, and a longer straight path never takes less
time. All per-segment work is vectorised with numpy; paths are short (tens to a few
hundred waypoints) and nothing is done per pixel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["KinematicsConfig", "KinematicsResult", "trajectory_time"]

#: Segments shorter than this (in pixels) count as repeated waypoints and are skipped.
ZERO_LENGTH_PX = 1e-9
#: Initial turns smaller than this (radians) are rounding noise and are not counted.
ZERO_TURN_RAD = 1e-9


@dataclass(frozen=True)
class KinematicsConfig:
    """Limits of the differential-drive robot and the map scale.

    Args:
        resolution_m_per_px: metres per map pixel. Default ``0.1``: the benchmark maps
            are 640x480 px dungeon maps with 32-px corridors, so 0.1 m/px gives 3.2-m
            corridors and a 64 m x 48 m map, a plausible indoor (office / warehouse) scale.
        max_speed_mps: top linear speed in m/s. Default ``2.0``, the top speed of the
            robot platform the method was demonstrated on.
        max_accel_mps2: bound on linear acceleration and deceleration in m/s^2.
            Default ``1.0``, a conservative navigation limit for a small wheeled base
            (0 to 2 m/s in 2 s over 2 m, i.e. 20 px, shorter than a corridor width).
        max_yaw_rate_radps: yaw rate of an in-place turn in rad/s. Default ``1.5``
            (about 86 deg/s: a quarter turn takes about 1.05 s, a U-turn about 2.1 s),
            a typical safe rotation speed for a skid-steer / differential-drive base.
        turn_in_place_deg: heading changes (degrees) larger than this make the robot stop
            and turn in place; smaller ones are taken on the move at
            ``max_speed_mps * cos(dtheta / 2)``. Default ``60``, between the two bends a
            path on a grid of nodes makes: a 45-deg bend (onto a diagonal) is taken on the
            move at ``0.92 * max_speed_mps``, a right angle or anything sharper stops the
            robot. At the threshold itself the corner speed is ``0.87 * max_speed_mps``,
            so the rule is a deliberate step, not a continuous one. Must lie
            in ``[0, 180)`` so that a U-turn is always an in-place turn.

    Raises:
        ValueError: a limit is not a positive finite number, or ``turn_in_place_deg``
            lies outside ``[0, 180)``.
    """

    resolution_m_per_px: float = 0.1
    max_speed_mps: float = 2.0
    max_accel_mps2: float = 1.0
    max_yaw_rate_radps: float = 1.5
    turn_in_place_deg: float = 60.0

    def __post_init__(self) -> None:
        for name in ("resolution_m_per_px", "max_speed_mps", "max_accel_mps2", "max_yaw_rate_radps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"KinematicsConfig.{name} must be a positive finite number, got {value!r}")
        if not (0.0 <= self.turn_in_place_deg < 180.0):
            raise ValueError(
                f"KinematicsConfig.turn_in_place_deg must lie in [0, 180), got {self.turn_in_place_deg!r}"
            )

    def corner_speed(self, heading_change_rad: np.ndarray | float) -> np.ndarray:
        """The speed limit at waypoints with the given unsigned heading changes.

        Args:
            heading_change_rad: unsigned heading change(s) ``|dtheta|`` in ``[0, pi]``,
                any shape.

        Returns:
            Array of the same shape, in m/s: 0 where the robot stops to turn in place
            (``|dtheta|`` above :attr:`turn_in_place_deg`), else
            ``max_speed_mps * cos(|dtheta| / 2)``.
        """
        dtheta = np.abs(np.asarray(heading_change_rad, dtype=np.float64))
        speed = self.max_speed_mps * np.cos(0.5 * dtheta)
        return np.where(dtheta > math.radians(self.turn_in_place_deg), 0.0, np.maximum(speed, 0.0))


@dataclass(frozen=True, eq=False)
class KinematicsResult:
    """Time and path statistics of one waypoint sequence.

    Args:
        time_s: total time in seconds (driving plus in-place turning).
        distance_m: path length in metres.
        distance_px: path length in pixels.
        mean_velocity_mps: ``distance_m / time_s`` (0 when ``time_s`` is 0); never above
            ``max_speed_mps``.
        mean_heading_change_deg: mean unsigned heading change over the interior waypoints
            of the path with repeated waypoints removed, in degrees (0 if there are none).
        turn_count: number of in-place turns (including the initial turn, if an initial
            heading was given and differs from the first segment's).
        turn_time_s: seconds spent turning in place (included in ``time_s``).
        arrival_times_s: ``(T,)`` time at which the robot first reaches each input
            waypoint (0 for the first; repeated waypoints share their first copy's time;
            the last equals ``time_s``).
    """

    time_s: float
    distance_m: float
    distance_px: float
    mean_velocity_mps: float
    mean_heading_change_deg: float
    turn_count: int
    turn_time_s: float
    arrival_times_s: np.ndarray = field(repr=False)


def _as_waypoints(waypoints: np.ndarray) -> np.ndarray:
    points = np.asarray(waypoints, dtype=np.float64)
    if points.size == 0:
        return points.reshape(0, 2)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"waypoints must have shape (T, 2), got {points.shape}")
    if not np.isfinite(points).all():
        raise ValueError("waypoints must be finite")
    return points


def _wrap_angle(angle: float) -> float:
    """Wrap an angle to ``(-pi, pi]``."""
    return math.pi - (math.pi - angle) % (2.0 * math.pi)


def trajectory_time(
    waypoints: np.ndarray,
    config: KinematicsConfig | None = None,
    *,
    initial_heading_rad: float | None = None,
) -> KinematicsResult:
    """Time for a differential-drive robot to drive through ``waypoints``, from rest to rest.

    See the module docstring for the model.

    Args:
        waypoints: ``(T, 2)`` pixel positions ``(x, y)`` visited in order; ``T`` may be 0
            or 1 (both give a zero result). Repeated consecutive waypoints are skipped.
        config: robot limits and map scale; the defaults of :class:`KinematicsConfig`
            when None.
        initial_heading_rad: the robot's heading at the start, in radians in the map's
            ``(x, y)`` frame (``atan2(dy, dx)``). None (default): the robot starts facing
            its first segment and the initial turn is free. Otherwise the robot first
            turns in place onto the first segment (whatever the angle).

    Returns:
        A :class:`KinematicsResult`.

    Raises:
        ValueError: ``waypoints`` is not an ``(T, 2)`` array of finite numbers.
    """
    cfg = KinematicsConfig() if config is None else config
    points = _as_waypoints(waypoints)
    n_input = points.shape[0]

    steps_px = np.diff(points, axis=0)  # (T-1, 2)
    step_len_px = np.hypot(steps_px[:, 0], steps_px[:, 1])
    moving = step_len_px > ZERO_LENGTH_PX
    segments_px = steps_px[moving]  # (S, 2)
    seg_len_px = step_len_px[moving]  # (S,)
    n_seg = seg_len_px.shape[0]

    if n_seg == 0:
        return KinematicsResult(
            time_s=0.0,
            distance_m=0.0,
            distance_px=0.0,
            mean_velocity_mps=0.0,
            mean_heading_change_deg=0.0,
            turn_count=0,
            turn_time_s=0.0,
            arrival_times_s=np.zeros(n_input, dtype=np.float64),
        )

    v_max = cfg.max_speed_mps
    accel = cfg.max_accel_mps2
    seg_len_m = seg_len_px * cfg.resolution_m_per_px

    # Unsigned heading change at each interior waypoint of the cleaned path: (S-1,).
    incoming, outgoing = segments_px[:-1], segments_px[1:]
    cross = incoming[:, 0] * outgoing[:, 1] - incoming[:, 1] * outgoing[:, 0]
    dot = np.einsum("ij,ij->i", incoming, outgoing)
    heading_change = np.abs(np.arctan2(cross, dot))

    # Speed limits at the S+1 cleaned waypoints: rest at both ends, corner rule inside.
    limit = np.zeros(n_seg + 1, dtype=np.float64)
    limit[1:-1] = cfg.corner_speed(heading_change)
    in_place = heading_change > math.radians(cfg.turn_in_place_deg)

    # Forward-backward pass in closed form: v_j^2 = min_k (c_k^2 + 2 a |S_j - S_k|).
    along = np.concatenate(([0.0], np.cumsum(seg_len_m)))  # (S+1,)
    limit_sq = limit**2
    forward = 2.0 * accel * along + np.minimum.accumulate(limit_sq - 2.0 * accel * along)
    backward = -2.0 * accel * along + np.minimum.accumulate((limit_sq + 2.0 * accel * along)[::-1])[::-1]
    speed_sq = np.clip(np.minimum(forward, backward), 0.0, v_max**2)
    speed_sq[[0, -1]] = 0.0

    # Time-optimal profile on each segment, given its feasible end speeds.
    u0, u1 = speed_sq[:-1], speed_sq[1:]
    peak_sq = np.minimum(v_max**2, accel * seg_len_m + 0.5 * (u0 + u1))
    peak_sq = np.maximum(peak_sq, np.maximum(u0, u1))  # guards rounding only
    v0, v1, peak = np.sqrt(u0), np.sqrt(u1), np.sqrt(peak_sq)
    ramp_m = (2.0 * peak_sq - u0 - u1) / (2.0 * accel)
    cruise_m = np.maximum(seg_len_m - ramp_m, 0.0)
    seg_time = (2.0 * peak - v0 - v1) / accel + cruise_m / peak  # (S,)

    # In-place turns: at sharp interior corners, and optionally before the first segment.
    turn_at_start = 0.0
    if initial_heading_rad is not None:
        first_heading = math.atan2(segments_px[0, 1], segments_px[0, 0])
        turn_at_start = abs(_wrap_angle(first_heading - float(initial_heading_rad)))
        if turn_at_start < ZERO_TURN_RAD:
            turn_at_start = 0.0
    interior_turn_time = np.where(in_place, heading_change, 0.0) / cfg.max_yaw_rate_radps  # (S-1,)
    start_turn_time = turn_at_start / cfg.max_yaw_rate_radps
    turn_time = float(interior_turn_time.sum()) + start_turn_time
    turn_count = int(in_place.sum()) + int(turn_at_start > 0.0)

    # Arrival time at each cleaned waypoint: turns happen after arriving, before leaving.
    wait = np.concatenate(([start_turn_time], interior_turn_time))  # before segment s
    arrival_clean = np.concatenate(([0.0], np.cumsum(wait + seg_time)))  # (S+1,)
    # Map every input waypoint to the cleaned waypoint it coincides with.
    clean_index = np.concatenate(([0], np.cumsum(moving)))  # (T,)
    arrival = arrival_clean[clean_index]

    time_s = float(arrival_clean[-1])
    distance_px = float(seg_len_px.sum())
    distance_m = float(seg_len_m.sum())
    mean_velocity = distance_m / time_s if time_s > 0.0 else 0.0
    mean_heading = float(np.degrees(heading_change).mean()) if heading_change.size else 0.0
    return KinematicsResult(
        time_s=time_s,
        distance_m=distance_m,
        distance_px=distance_px,
        mean_velocity_mps=mean_velocity,
        mean_heading_change_deg=mean_heading,
        turn_count=turn_count,
        turn_time_s=turn_time,
        arrival_times_s=arrival,
    )
