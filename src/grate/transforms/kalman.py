"""Kalman waypoint fusion as TorchRL components.

Two pieces, composed onto any env + planner pair without changing either:

* :class:`KalmanWaypointFilter` — an env transform that owns one constant-velocity Kalman
  filter per env, feeds it the executed waypoints (the robot position after each step),
  re-initialises it on reset, and emits the predicted next-waypoint distribution as
  observation entries ``kalman_mean`` ``(2,)`` and ``kalman_covariance`` ``(2, 2)``.
* :class:`KalmanFusion` — a stateless module placed after the policy: it reads the policy's
  distribution over neighbour slots (``probs``), evaluates the predicted density ``f`` at each
  candidate waypoint, and writes ``action = argmax_a π(a) + f(a) / Σ_valid f``, so the recorded
  action is the executed one.

Training is untouched: SAC keeps using the plain actor.

Examples:
    >>> from torchrl.envs import TransformedEnv
    >>> from grate.planners import make_planner
    >>> env = TransformedEnv(ExplorationEnv(), KalmanWaypointFilter())
    >>> policy = with_kalman_fusion(make_planner("utility", temperature=0.5))
    >>> td = env.rollout(64, policy)
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from grate import keys
from grate.transforms.kalman_filter import KalmanConfig, WaypointKalmanFilter, fuse, gaussian_density


class KalmanWaypointFilter(Transform):
    """Env transform: a constant-velocity Kalman filter over the executed waypoints.

    One :class:`~grate.transforms.kalman_filter.WaypointKalmanFilter` per env of the parent's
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
        self._filters: list[WaypointKalmanFilter] = []

    def _batch_filters(self, batch_shape: torch.Size) -> list[WaypointKalmanFilter]:
        count = int(np.prod(batch_shape)) if len(batch_shape) else 1
        if len(self._filters) != count:
            self._filters = [WaypointKalmanFilter(self.config) for _ in range(count)]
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


class KalmanFusion(TensorDictModuleBase):
    """Fuse a policy's slot distribution with the Kalman prediction and pick the waypoint.

    ``π'(a) = π(a) + f(a) / Σ_{valid b} f(b)``, with ``f(a)`` the predicted Gaussian density at
    the pixel position of neighbour slot ``a``; the action is ``argmax π'`` over valid slots.

    Args:
        x_scale, y_scale: the env's node-feature normalisation (positions = features · scale).

    Shapes:
        reads ``probs`` (..., K), ``node_features`` (..., N, 4), ``neighbours`` (..., N, K),
        ``current_node`` (..., 1), ``action_mask`` (..., K), ``kalman_mean`` (..., 2),
        ``kalman_covariance`` (..., 2, 2); writes ``action`` (...) and ``fused_probs`` (..., K).
    """

    in_keys = [
        keys.PROBS,
        keys.NODE_FEATURES,
        keys.NEIGHBOURS,
        keys.CURRENT_NODE,
        keys.ACTION_MASK,
        keys.KALMAN_MEAN,
        keys.KALMAN_COVARIANCE,
    ]
    out_keys = [keys.ACTION, keys.FUSED_PROBS]

    def __init__(self, x_scale: float = 640.0, y_scale: float = 480.0):
        super().__init__()
        self.scale = (float(x_scale), float(y_scale))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        missing = [key for key in self.in_keys if key not in tensordict.keys()]
        if missing:
            raise KeyError(
                f"KalmanFusion needs {missing}: the policy must emit '{keys.PROBS}' (classical planners "
                f"need temperature > 0) and the env needs the KalmanWaypointFilter transform"
            )
        batch = tensordict.batch_size
        probs = tensordict.get(keys.PROBS).reshape(-1, tensordict.get(keys.PROBS).shape[-1])
        k = probs.shape[-1]
        features = tensordict.get(keys.NODE_FEATURES)
        n = features.shape[-2]
        features = features.reshape(-1, n, 4)
        neighbours = tensordict.get(keys.NEIGHBOURS).reshape(-1, n, k).long()
        current = tensordict.get(keys.CURRENT_NODE).reshape(-1).long()
        rows = torch.arange(len(current))
        slots = neighbours[rows, current]  # (B, K) node index of each slot
        scale = torch.tensor(self.scale, dtype=features.dtype)
        candidates = (features[rows[:, None], slots, :2] * scale).cpu().numpy()  # (B, K, 2) px
        mask = tensordict.get(keys.ACTION_MASK).reshape(-1, k).cpu().numpy()
        means = tensordict.get(keys.KALMAN_MEAN).reshape(-1, 2).cpu().numpy()
        covs = tensordict.get(keys.KALMAN_COVARIANCE).reshape(-1, 2, 2).cpu().numpy()
        p = probs.detach().cpu().numpy()
        fused = np.stack(
            [
                fuse(p[b], gaussian_density(candidates[b], means[b], covs[b]), mask[b])
                if np.abs(covs[b]).sum() > 0
                else np.where(mask[b], p[b], -np.inf)
                for b in range(len(p))
            ]
        )
        action = torch.from_numpy(fused.argmax(-1)).reshape(batch)
        tensordict.set(keys.ACTION, action.to(tensordict.device))
        tensordict.set(keys.FUSED_PROBS, torch.from_numpy(fused.astype(np.float32)).reshape(*batch, k).to(tensordict.device))
        return tensordict


def with_kalman_fusion(policy: TensorDictModuleBase, x_scale: float = 640.0, y_scale: float = 480.0) -> TensorDictSequential:
    """``policy`` followed by :class:`KalmanFusion` (the policy's own action is overwritten)."""
    return TensorDictSequential(policy, KalmanFusion(x_scale, y_scale))
