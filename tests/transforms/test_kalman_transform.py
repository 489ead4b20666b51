"""The Kalman transform and fusion module inside TorchRL envs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import ActionMask, ParallelEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from grate import keys
from grate.envs import ExplorationEnv
from grate.maps import GeneratedMapSet, GridMap, MapSet
from grate.transforms import KalmanConfig, KalmanFusion, KalmanWaypointTransform, with_kalman_fusion


class OneMap(MapSet):
    def __init__(self, grid_map: GridMap):
        self.grid_map = grid_map

    @property
    def is_finite(self) -> bool:
        return True

    def _size(self) -> int:
        return 1

    def get(self, index: int) -> GridMap:
        return self.grid_map


def corridor_map() -> GridMap:
    """A straight 36-px corridor holding two lattice rows (y = 117 and 135)."""
    free = np.zeros((200, 640), dtype=bool)
    free[110:146, 4:636] = True
    return GridMap(free, (9, 117), "corridor")


class SlotScorer(TensorDictModuleBase):
    """Writes ``probs`` from a score of each neighbour's offset (dx, dy) from the robot."""

    in_keys = [keys.NODE_POSITIONS, keys.NEIGHBOURS, keys.CURRENT_NODE, keys.ACTION_MASK]
    out_keys = [keys.PROBS, keys.ACTION]

    def __init__(self, score):
        super().__init__()
        self.score = score

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        pos, nbrs = td[keys.NODE_POSITIONS], td[keys.NEIGHBOURS].long()
        cur = td[keys.CURRENT_NODE].reshape(-1)[0]
        offsets = (pos[nbrs[cur]] - pos[cur]).round()
        weights = torch.tensor([self.score(float(dx), float(dy)) for dx, dy in offsets.tolist()])
        weights = torch.where(td[keys.ACTION_MASK], weights, torch.zeros(()))
        probs = weights / weights.sum()
        td[keys.PROBS] = probs
        td[keys.ACTION] = probs.argmax()
        return td


def prefer_diagonal(dx: float, dy: float) -> float:
    """Forward moves only; a diagonal step is marginally preferred to a straight one."""
    if dx <= 0 or dx > 20:
        return 1e-6
    return 0.51 if dy != 0 else 0.49


def row_changes(td) -> int:
    ys = td["next", keys.ROBOT_POSITION][:, 1]
    return int((ys[1:] != ys[:-1]).sum())


def test_straight_corridor_fusion_keeps_heading():
    # A filter that trusts the waypoints extrapolates a diagonal step out of the corridor,
    # so it favours the straight neighbour. (The broad default prediction is symmetric
    # about a zig-zag and only tips near-ties towards the averaged heading.)
    sharp = KalmanConfig(process_noise=25.0, measurement_noise=2.0)
    env = TransformedEnv(ExplorationEnv(map_set=OneMap(corridor_map()), max_steps=20), KalmanWaypointTransform(sharp))
    plain = env.rollout(20, SlotScorer(prefer_diagonal))
    fused = env.rollout(20, with_kalman_fusion(SlotScorer(prefer_diagonal)))
    assert row_changes(plain) >= 15, "the unfused policy should zig-zag between the rows"
    assert row_changes(fused) <= 3, "fusion should keep the heading"
    # The recorded action is the executed one: replaying it gives the same path.
    assert torch.equal(fused[keys.ACTION], fused[keys.FUSED_PROBS].argmax(-1))


def test_fusion_never_picks_an_invalid_slot():
    torch.manual_seed(0)
    fusion = KalmanFusion()
    env = TransformedEnv(ExplorationEnv(map_width=320, map_height=240, max_nodes=160, seed=1), KalmanWaypointTransform())
    td = env.reset()
    for _ in range(30):
        # Adversarial policy: all mass on invalid slots.
        mask = td[keys.ACTION_MASK]
        probs = (~mask).float() + 1e-9
        td[keys.PROBS] = probs / probs.sum()
        td = fusion(td)
        assert mask[td[keys.ACTION]].item()
        assert torch.isinf(td[keys.FUSED_PROBS][~mask]).all()
        td = env.step(td)["next"]
        if td[keys.DONE].item():
            td = env.reset()


def test_reset_clears_the_filter():
    env = TransformedEnv(ExplorationEnv(map_set=OneMap(corridor_map()), max_steps=6), KalmanWaypointTransform())
    first = env.rollout(6, SlotScorer(prefer_diagonal))
    second = env.rollout(6, SlotScorer(prefer_diagonal))
    assert torch.equal(first["next", keys.KALMAN_MEAN], second["next", keys.KALMAN_MEAN])
    reset = env.reset()
    assert torch.allclose(reset[keys.KALMAN_MEAN], reset[keys.ROBOT_POSITION], atol=1e-4)


def test_missing_probs_has_a_clear_error():
    env = TransformedEnv(ExplorationEnv(map_width=320, map_height=240, max_nodes=160, seed=0), KalmanWaypointTransform())
    with pytest.raises(KeyError, match="temperature"):
        KalmanFusion()(env.reset())


def make_filtered_env():
    return TransformedEnv(
        ExplorationEnv(map_set=GeneratedMapSet(seed=5, width=320, height=240), max_nodes=160, max_steps=6),
        KalmanWaypointTransform(),
    )


def test_inside_parallel_env():
    env = TransformedEnv(ParallelEnv(2, make_filtered_env, mp_start_method="spawn"), ActionMask())
    try:
        check_env_specs(env)
        td = env.rollout(8, break_when_any_done=False)
        assert td["next", keys.KALMAN_MEAN].shape == (2, 8, 2)
        assert td["next", keys.KALMAN_COVARIANCE].shape == (2, 8, 2, 2)
        # After each auto-reset the prediction restarts at the robot's start position.
        done = td["next", keys.DONE][:, :-1, 0]
        assert done.any()  # max_steps=6 within 8 steps
        after_reset = torch.zeros_like(td[keys.DONE][..., 0])
        after_reset[:, 1:] = done
        assert torch.allclose(td[keys.KALMAN_MEAN][after_reset], td[keys.ROBOT_POSITION][after_reset], atol=1e-4)
        assert not torch.allclose(td[keys.KALMAN_MEAN][:, 3], td[keys.ROBOT_POSITION][:, 3], atol=1e-4)
    finally:
        env.close()
