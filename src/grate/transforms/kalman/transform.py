"""The Kalman waypoint filter as a TorchRL env transform: one filter per env, predicting the
next waypoint as observation entries."""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from grate import keys
from grate.transforms.kalman.filter import ConstantVelocityKalmanFilter, KalmanConfig

__all__ = ["KalmanWaypointTransform"]


class KalmanWaypointTransform(Transform):
    """Env transform: a constant-velocity Kalman filter over the executed waypoints.

    One :class:`~grate.transforms.kalman.filter.ConstantVelocityKalmanFilter` per env of the parent's
    batch; each is reset (to the start position, zero velocity) when its env resets, and
    updated with the robot position after every step. Works inside ``ParallelEnv`` workers
    and on the outside of a batched env.

    Args:
        config: filter noise settings.

    Shapes:
        in: ``robot_position`` (..., 2) px. out: ``kalman_mean`` (..., 2) px and
        ``kalman_covariance`` (..., 2, 2) px² — the predicted next waypoint.
    """

    def __init__(self, config: KalmanConfig | None = None):
        super().__init__(in_keys=[keys.ROBOT_POSITION], out_keys=[keys.KALMAN_MEAN, keys.KALMAN_COVARIANCE])
        self.config = config or KalmanConfig()
        self._filters: list[ConstantVelocityKalmanFilter] = []

    def _batch_filters(self, batch_shape: torch.Size) -> list[ConstantVelocityKalmanFilter]:
        count = int(np.prod(batch_shape)) if len(batch_shape) else 1
        if len(self._filters) != count:
            self._filters = [ConstantVelocityKalmanFilter(self.config) for _ in range(count)]
        return self._filters

    def _write_prediction(self, td: TensorDictBase, rows: np.ndarray | None = None) -> None:
        filters = self._batch_filters(td.batch_size)
        means = np.zeros((len(filters), 2), dtype=np.float32)
        covs = np.zeros((len(filters), 2, 2), dtype=np.float32)
        for i, kf in enumerate(filters):
            if kf.initialised:
                means[i], covs[i] = kf.predict_position()
        shape = td.batch_size
        td.set(keys.KALMAN_MEAN, torch.from_numpy(means).reshape(*shape, 2).to(td.device))
        td.set(keys.KALMAN_COVARIANCE, torch.from_numpy(covs).reshape(*shape, 2, 2).to(td.device))

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        filters = self._batch_filters(tensordict_reset.batch_size)
        positions = tensordict_reset.get(keys.ROBOT_POSITION).reshape(-1, 2).cpu().numpy()
        reset = None if tensordict is None else tensordict.get("_reset", None)
        reset = np.ones(len(filters), bool) if reset is None else reset.reshape(len(filters), -1).any(-1).cpu().numpy()
        for kf, position, is_reset in zip(filters, positions, reset):
            if is_reset or not kf.initialised:
                kf.reset(position.astype(np.float64))
        self._write_prediction(tensordict_reset)
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        filters = self._batch_filters(next_tensordict.batch_size)
        positions = next_tensordict.get(keys.ROBOT_POSITION).reshape(-1, 2).cpu().numpy()
        for kf, position in zip(filters, positions):
            kf.update(position.astype(np.float64))
        self._write_prediction(next_tensordict)
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = observation_spec.shape
        observation_spec[keys.KALMAN_MEAN] = Unbounded((*shape, 2), dtype=torch.float32, device=observation_spec.device)
        observation_spec[keys.KALMAN_COVARIANCE] = Unbounded(
            (*shape, 2, 2), dtype=torch.float32, device=observation_spec.device
        )
        return observation_spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}(config={self.config})"
