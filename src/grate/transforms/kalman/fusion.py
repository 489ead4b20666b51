"""Kalman waypoint fusion: the density and fusion rule, and the module that applies them.

Two pieces, composed onto any env + planner pair without changing either:

* :class:`~grate.transforms.kalman.transform.KalmanWaypointTransform` — an env transform
  that owns one constant-velocity Kalman filter per env, feeds it the executed waypoints (the robot position after each step),
  re-initialises it on reset, and emits the predicted next-waypoint distribution as
  observation entries ``kalman_mean`` ``(2,)`` and ``kalman_covariance`` ``(2, 2)``.
* :class:`KalmanFusion` — a stateless module placed after the policy: it reads the policy's
  distribution over neighbour slots (``probs``), evaluates the predicted density ``f`` at each
  candidate waypoint, and writes ``action = argmax_a π(a) + f(a) / Σ_valid f``, so the recorded
  action is the executed one.

Training is untouched: SAC keeps using the plain actor.

Examples:
    >>> from torchrl.envs import TransformedEnv
    >>> from grate.envs import ExplorationEnv
    >>> from grate.planners import make_planner
    >>> from grate.transforms import KalmanWaypointTransform, with_kalman_fusion
    >>> env = TransformedEnv(ExplorationEnv(), KalmanWaypointTransform())
    >>> policy = with_kalman_fusion(make_planner("utility", temperature=0.5))
    >>> td = env.rollout(64, policy)
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.stats import multivariate_normal
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential

from grate import keys

__all__ = ["KalmanFusion", "fuse", "gaussian_density", "with_kalman_fusion"]


def gaussian_density(points: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Bivariate normal density at each point
    (:class:`scipy.stats.multivariate_normal` with ``allow_singular=True``).

    The covariance is symmetrised first; a singular one gives the degenerate density on its
    support instead of failing. Far points underflow to exactly 0 (never NaN).

    Args:
        points: ``(M, 2)`` query points in px.
        mean: ``(2,)`` mean in px.
        cov: ``(2, 2)`` covariance in px^2.

    Returns:
        ``(M,)`` float64 densities in 1/px^2.

    Raises:
        ValueError: bad shapes or non-finite inputs.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points must have shape (M, 2), got {pts.shape}")
    mu = np.asarray(mean, dtype=np.float64).reshape(-1)
    sigma = np.asarray(cov, dtype=np.float64)
    if mu.shape != (2,) or sigma.shape != (2, 2):
        raise ValueError(f"mean must be (2,) and cov (2, 2), got {mu.shape} and {sigma.shape}")
    if not (np.isfinite(mu).all() and np.isfinite(sigma).all()):
        raise ValueError("mean and cov must be finite")
    if len(pts) == 0:
        return np.zeros(0)
    density = multivariate_normal(mu, 0.5 * (sigma + sigma.T), allow_singular=True)
    with np.errstate(under="ignore"):
        return np.atleast_1d(density.pdf(pts)).reshape(len(pts))


def fuse(probs: np.ndarray, density: np.ndarray, valid_mask: np.ndarray) -> np.ndarray:
    """Add the normalised predicted density to the action probabilities.

    ``fused(a) = probs(a) + density(a) / sum_{valid b} density(b)`` on valid slots and
    ``-inf`` on invalid ones, so ``argmax`` always picks a valid slot. Invalid slots'
    density is ignored (treated as 0); NaN or negative densities count as 0. Where the
    valid densities sum to 0 (all underflowed), the result is ``probs`` on the valid slots.
    Leading batch dimensions are allowed: every row ``[..., :]`` is fused on its own.

    Args:
        probs: ``(..., K)`` action probabilities (finite on valid slots).
        density: ``(..., K)`` predicted density at each slot's candidate position.
        valid_mask: ``(..., K)`` bool, True for selectable slots; at least one per row.

    Returns:
        ``(..., K)`` float64 fused scores (``-inf`` on invalid slots).

    Raises:
        ValueError: shapes differ, a row has no valid slot, or a valid slot's
            probability is not finite.
    """
    p = np.asarray(probs, dtype=np.float64)
    f = np.asarray(density, dtype=np.float64)
    valid = np.asarray(valid_mask, dtype=bool)
    if not (p.shape == f.shape == valid.shape) or p.ndim == 0:
        raise ValueError(
            f"probs, density and valid_mask must share a shape (..., K), got {p.shape}, {f.shape}, {valid.shape}"
        )
    if not valid.any(axis=-1).all():
        raise ValueError("fuse: every row needs at least one valid slot")
    if not np.isfinite(p[valid]).all():
        raise ValueError("fuse: probabilities of valid slots must be finite")
    f = np.where(valid & np.isfinite(f) & (f > 0.0), f, 0.0)
    total = f.sum(axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        bonus = np.where(total > 0.0, f / total, 0.0)
    return np.where(valid, p + bonus, -np.inf)


class KalmanFusion(TensorDictModuleBase):
    """Fuse a policy's slot distribution with the Kalman prediction and pick the waypoint.

    ``π'(a) = π(a) + f(a) / Σ_{valid b} f(b)``, with ``f(a)`` the predicted Gaussian density at
    the pixel position of neighbour slot ``a``; the action is ``argmax π'`` over valid slots.

    Shapes:
        reads ``probs`` (..., K), ``node_positions`` (..., N, 2) px, ``neighbours`` (..., N, K),
        ``current_node`` (..., 1), ``action_mask`` (..., K), ``kalman_mean`` (..., 2),
        ``kalman_covariance`` (..., 2, 2); writes ``action`` (...) and ``fused_probs`` (..., K).
    """

    in_keys = [
        keys.PROBS,
        keys.NODE_POSITIONS,
        keys.NEIGHBOURS,
        keys.CURRENT_NODE,
        keys.ACTION_MASK,
        keys.KALMAN_MEAN,
        keys.KALMAN_COVARIANCE,
    ]
    out_keys = [keys.ACTION, keys.FUSED_PROBS]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        missing = [key for key in self.in_keys if key not in tensordict.keys()]
        if missing:
            raise KeyError(
                f"KalmanFusion needs {missing}: the policy must emit '{keys.PROBS}' (classical planners "
                f"need temperature > 0) and the env needs the KalmanWaypointTransform transform"
            )
        batch = tensordict.batch_size
        probs = tensordict.get(keys.PROBS).reshape(-1, tensordict.get(keys.PROBS).shape[-1])
        k = probs.shape[-1]
        positions = tensordict.get(keys.NODE_POSITIONS)
        n = positions.shape[-2]
        positions = positions.reshape(-1, n, 2)
        neighbours = tensordict.get(keys.NEIGHBOURS).reshape(-1, n, k).long()
        current = tensordict.get(keys.CURRENT_NODE).reshape(-1).long()
        rows = torch.arange(len(current))
        slots = neighbours[rows, current]  # (B, K) node index of each slot
        candidates = positions[rows[:, None], slots].cpu().numpy()  # (B, K, 2) px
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


def with_kalman_fusion(policy: TensorDictModuleBase) -> TensorDictSequential:
    """``policy`` followed by :class:`KalmanFusion` (the policy's own action is overwritten)."""
    return TensorDictSequential(policy, KalmanFusion())
