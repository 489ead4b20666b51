"""The belief-context columns of observation layout 3, against a direct count on the belief."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from torchrl.envs.utils import check_env_specs

from grate.envs import ExplorationEnv, ExplorationEnvConfig, ObservationLayout, build_observation
from grate.envs.observation import (
    CONTEXT_FEATURE_NAMES,
    FEATURE_NAMES,
    follow_policy_layout,
    layout_version_of_width,
)
from grate.maps import generate_dungeon
from grate.sim import Exploration
from grate.sim.belief import OCCUPIED, UNKNOWN
from tests.sim.helpers import chased

CONTEXT = ObservationLayout(max_nodes=400, context=True)


def direct_context(episode: Exploration, layout: ObservationLayout, positions: np.ndarray) -> np.ndarray:
    """``(n, 4)``: the four columns counted pixel block by pixel block on the belief itself
    (a block is unknown when it holds an unknown pixel and no obstacle, occupied when it
    holds an obstacle or reaches past the map, as the frontier detector pools it)."""
    cell = episode.frontier_grid.cell
    h, w = episode.belief.shape
    rows, cols = -(-h // cell), -(-w // cell)
    padded = np.full((rows * cell, cols * cell), OCCUPIED, dtype=np.uint8)
    padded[:h, :w] = episode.belief
    blocks = padded.reshape(rows, cell, cols, cell).transpose(0, 2, 1, 3).reshape(rows, cols, -1)
    occupied = (blocks == OCCUPIED).any(-1)
    unknown = (blocks == UNKNOWN).any(-1) & ~occupied
    frontier = episode.frontier_mask
    near, far = round(layout.context_near / cell), round(layout.context_far / cell)
    out = np.zeros((len(positions), 4))
    for i, (x, y) in enumerate(positions.astype(np.int64)):
        r, c = min(y // cell, rows - 1), min(x // cell, cols - 1)

        def square(grid, half):
            return grid[max(r - half, 0): r + half + 1, max(c - half, 0): c + half + 1].sum()

        out[i] = (square(unknown, near) / (2 * near + 1) ** 2, square(unknown, far) / (2 * far + 1) ** 2,
                  square(occupied, near) / (2 * near + 1) ** 2, min(square(frontier, far) / layout.frontier_scale, 1))
    return out


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000), steps=st.integers(0, 40))
def test_the_context_columns_count_the_pooled_belief_around_each_node(seed, steps):
    episode = chased(Exploration(generate_dungeon(seed, 320, 240)), steps)
    obs = build_observation(episode, CONTEXT)
    n = int(obs["node_count"][0])
    features = obs["node_features"][:n]
    assert features.shape[1] == len(FEATURE_NAMES) + len(CONTEXT_FEATURE_NAMES) == CONTEXT.num_features
    expected = direct_context(episode, CONTEXT, obs["node_positions"][:n])
    np.testing.assert_allclose(features[:, len(FEATURE_NAMES):], expected, rtol=0, atol=1e-6)
    assert ((features[:, 6:] >= 0) & (features[:, 6:] <= 1)).all()
    # The first six columns are layout 2's, whatever the context.
    plain = build_observation(episode, dataclasses.replace(CONTEXT, context=False))
    np.testing.assert_array_equal(plain["node_features"][:n], features[:, : len(FEATURE_NAMES)])


def test_exploring_uncovers_the_unknown_around_the_start():
    episode = Exploration(generate_dungeon(4, 320, 240))
    first = build_observation(episode, CONTEXT)["node_features"][0, 6]  # node 0: the start
    assert build_observation(chased(episode, 30), CONTEXT)["node_features"][0, 6] < first


def test_the_env_with_the_context_passes_the_spec_check():
    env = ExplorationEnv(config=dataclasses.replace(ExplorationEnvConfig(map_width=320, map_height=240),
                                                    layout=ObservationLayout(max_nodes=120, context=True)))
    check_env_specs(env)
    assert env.reset()["node_features"].shape == (120, 10)
    assert env.config.layout.version == 3 and env.config.layout.feature_names[6:] == CONTEXT_FEATURE_NAMES


def test_a_layout_follows_the_policy_and_refuses_a_contradicting_setting():
    plain = ObservationLayout()
    assert plain.context is None and plain.version == 2 and plain.num_features == 6
    assert follow_policy_layout(plain, None) is plain
    assert follow_policy_layout(plain, 3).context is True and follow_policy_layout(plain, 2).context is False
    with pytest.raises(ValueError, match=r"env.layout.context=false gives observation layout 2, but policy.pt reads "
                                         r"layout 3"):
        follow_policy_layout(dataclasses.replace(plain, context=False), 3, source="policy.pt")
    with pytest.raises(ValueError, match="trained on observation layout 1"):
        follow_policy_layout(plain, 1)
    assert [layout_version_of_width(w) for w in (6, 10)] == [2, 3]
    with pytest.raises(ValueError, match="node_dim=7 matches no observation layout"):
        layout_version_of_width(7)
    with pytest.raises(ValueError, match="context_far must be > 0"):
        ObservationLayout(context=True, context_far=0)
