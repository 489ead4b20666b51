"""The constant-velocity Kalman filter over executed waypoints (numpy and filterpy only).

A constant-velocity Kalman filter tracks the executed waypoints (the nodes the robot has
driven to, one per decision step) and predicts where the next one should be if the robot
kept going the way it was going. The prediction is a 2D Gaussian over the map; its
density at each candidate neighbour is added to the policy's action probabilities, so
that among near-equally good candidates the one that continues the current motion wins::

    pi'(a) = pi(a) + f(a) / sum_{valid b} f(b)

with ``f`` the predicted density at candidate ``a``'s position.

Filter model (pixels, one time unit = one decision step):

* state ``x = [px, py, vx, vy]`` (position in px, velocity in px/step),
* transition ``F = [[1, 0, dt, 0], [0, 1, 0, dt], [0, 0, 1, 0], [0, 0, 0, 1]]``,
* observation ``H = [[1, 0, 0, 0], [0, 1, 0, 0]]`` (the executed waypoint),
* process noise ``Q``: discrete white-noise acceleration
  (:func:`filterpy.common.Q_discrete_white_noise`, one block per axis) with variance
  :attr:`KalmanConfig.process_noise`,
* measurement noise ``R = measurement_noise**2 * I``.

This module is framework-free; :mod:`grate.transforms.kalman.transform` runs one filter per
env as a TorchRL transform, and :mod:`grate.transforms.kalman.fusion` fuses its prediction
with a policy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

__all__ = ["ConstantVelocityKalmanFilter", "KalmanConfig"]


@dataclass(frozen=True)
class KalmanConfig:
    """Parameters of the constant-velocity waypoint filter (defaults are a starting point to tune).

    Args:
        dt: time between two waypoints, in decision steps. Default ``1.0``: one executed
            waypoint per decision step, so velocities are in px per step.
        process_noise: variance of the white-noise acceleration in (px/step^2)^2, passed as
            ``var`` to :func:`filterpy.common.Q_discrete_white_noise`. Default ``400.0``
            (std 20 px/step^2, about one lattice step): the robot turns often, so the
            velocity must re-align within a step or two of a turn.
        measurement_noise: standard deviation of the observed waypoint, in px
            (``R = measurement_noise**2 * I``). Default ``20.0``. The waypoints themselves
            are exact; the larger value is a deliberate smoothing choice: it keeps one
            uneven lattice step from dominating the velocity, and it widens the predicted
            density (the prediction includes ``R``) to about the spacing of the candidate
            waypoints, so that ``f / sum f`` tips near-ties of the policy instead of
            overruling it (2 px made the robot ignore the frontiers: 12 % success).
            Both defaults were tuned on 60 training maps with ``planner=utility
            planner.temperature=0.5`` over process noise 10–1000 and measurement noise
            2–70; this pair gave the lowest kinematic time (−5 %) at +1.6 % distance.
        initial_position_std: standard deviation of the position after :meth:`reset`,
            in px. Default ``2.0`` (same as ``measurement_noise``: the reset position is
            an observed waypoint).
        initial_velocity_std: standard deviation of each velocity component after
            :meth:`reset`, in px/step. Default ``50.0``: larger than any plausible step,
            so before the robot has moved the prediction is nearly flat over the
            candidates and fusion leaves the policy's ranking unchanged.

    Raises:
        ValueError: a parameter is not a positive finite number.
    """

    dt: float = 1.0
    process_noise: float = 400.0
    measurement_noise: float = 20.0
    initial_position_std: float = 2.0
    initial_velocity_std: float = 50.0

    def __post_init__(self) -> None:
        for name in ("dt", "process_noise", "measurement_noise", "initial_position_std", "initial_velocity_std"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"KalmanConfig.{name} must be a positive finite number, got {value!r}")

    def transition_matrix(self) -> np.ndarray:
        """``F``, ``(4, 4)``: constant-velocity transition for state ``[x, y, vx, vy]``."""
        f = np.eye(4)
        f[0, 2] = f[1, 3] = self.dt
        return f

    def observation_matrix(self) -> np.ndarray:
        """``H``, ``(2, 4)``: the position is observed."""
        return np.eye(2, 4)

    def process_noise_matrix(self) -> np.ndarray:
        """``Q``, ``(4, 4)``: discrete white-noise acceleration, one block per axis."""
        return Q_discrete_white_noise(dim=2, dt=self.dt, var=self.process_noise, block_size=2, order_by_dim=False)

    def measurement_noise_matrix(self) -> np.ndarray:
        """``R``, ``(2, 2)``: ``measurement_noise**2 * I``."""
        return np.eye(2) * self.measurement_noise**2

    def initial_covariance(self) -> np.ndarray:
        """``P0``, ``(4, 4)``: diagonal, position then velocity variances."""
        return np.diag([self.initial_position_std**2] * 2 + [self.initial_velocity_std**2] * 2)


def _as_point(position: np.ndarray, what: str) -> np.ndarray:
    point = np.asarray(position, dtype=np.float64).reshape(-1)
    if point.shape != (2,) or not np.isfinite(point).all():
        raise ValueError(f"{what} must be a finite (x, y) pair, got {position!r}")
    return point


class ConstantVelocityKalmanFilter:
    """Constant-velocity Kalman filter over executed waypoints (a thin layer over filterpy).

    Call :meth:`reset` with the start position, then :meth:`update` with each executed
    waypoint; :meth:`predict_position` gives the Gaussian over the next waypoint.

    Args:
        config: filter parameters; :class:`KalmanConfig` defaults when None.
    """

    def __init__(self, config: KalmanConfig | None = None) -> None:
        self.config = KalmanConfig() if config is None else config
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.F = self.config.transition_matrix()
        kf.H = self.config.observation_matrix()
        kf.Q = self.config.process_noise_matrix()
        kf.R = self.config.measurement_noise_matrix()
        self._kf = kf
        self._initialised = False

    @property
    def initialised(self) -> bool:
        """Whether :meth:`reset` has been called."""
        return self._initialised

    @property
    def state(self) -> np.ndarray:
        """Copy of the state ``[x, y, vx, vy]``, shape ``(4,)``."""
        return self._kf.x.reshape(-1).copy()

    @property
    def covariance(self) -> np.ndarray:
        """Copy of the state covariance, shape ``(4, 4)``."""
        return self._kf.P.copy()

    def reset(self, position: np.ndarray) -> None:
        """Restart the track at ``position`` with zero velocity and a wide velocity prior.

        Args:
            position: ``(2,)`` start position ``(x, y)`` in px.

        Raises:
            ValueError: ``position`` is not a finite pair.
        """
        point = _as_point(position, "position")
        self._kf.x = np.concatenate([point, np.zeros(2)]).reshape(4, 1)
        self._kf.P = self.config.initial_covariance()
        self._initialised = True

    def update(self, position: np.ndarray) -> None:
        """Advance one step: predict, then correct with the executed waypoint.

        Args:
            position: ``(2,)`` the waypoint just executed, ``(x, y)`` in px.

        Raises:
            RuntimeError: :meth:`reset` has not been called.
            ValueError: ``position`` is not a finite pair.
        """
        self._check_initialised()
        point = _as_point(position, "position")
        self._kf.predict()
        self._kf.update(point.reshape(2, 1))

    def predict_position(self) -> tuple[np.ndarray, np.ndarray]:
        """The predicted next waypoint, without changing the filter.

        Returns:
            ``(mean, cov)``: ``(2,)`` predicted waypoint ``H x^-`` in px and its
            ``(2, 2)`` covariance ``H P^- H^T + R`` in px^2 (the distribution of the next
            observed waypoint, i.e. the innovation covariance), where
            ``x^- = F x`` and ``P^- = F P F^T + Q``.

        Raises:
            RuntimeError: :meth:`reset` has not been called.
        """
        self._check_initialised()
        x, p = self._kf.get_prediction()
        return x[:2, 0].copy(), p[:2, :2] + self._kf.R

    def _check_initialised(self) -> None:
        if not self._initialised:
            raise RuntimeError("ConstantVelocityKalmanFilter: call reset(position) before update / predict_position")
