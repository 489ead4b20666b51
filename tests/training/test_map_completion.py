"""Training the map-completion network: its states, its labels, a fit that learns, and the app."""

import numpy as np
import pytest
import torch

from grate.cli.train_completion import main
from grate.maps import generate_dungeon
from grate.modules.map_completion import MapCompletionConfig, MapCompletionNet, belief_blocks, load_map_completion
from grate.sim.exploration import Exploration, SimConfig
from grate.training.map_completion import (
    CompletionTrainingConfig,
    collect_completion_states,
    completion_loss,
    train_map_completion,
)

MAPS = [generate_dungeon(seed, 320, 240) for seed in (1, 2)]


@pytest.fixture(scope="module")
def states():
    return collect_completion_states(MAPS, block=4, keep=0.5, seed=3)


def test_states_are_beliefs_at_block_resolution_labelled_by_their_map(states):
    assert states.known.shape[1:] == (2, 64, 80) and states.known.dtype == np.uint8
    assert states.truth.shape == (2, 64, 80) and set(np.unique(states.map_index)) == {0, 1}
    assert states.known.sum(1).max() <= 16  # at most a block's pixels
    for i in range(len(states)):
        x, y = states.features(i)
        grid_map = MAPS[states.map_index[i]]
        np.testing.assert_allclose(y, belief_blocks(grid_map.free.astype(np.uint8), 4)[0], atol=1e-6)
        # The belief never contradicts the ground truth, block by block.
        assert (x[0] <= y + 1e-6).all() and (x[1] <= x[3] - y + 1e-6).all()
        np.testing.assert_allclose(x[:3].sum(0), x[3], atol=1e-6)


def test_the_reset_state_is_the_first_scan():
    states = collect_completion_states(MAPS[:1], keep=1.0, seed=0)
    first = Exploration(MAPS[0], SimConfig(done_rule="coverage")).belief
    np.testing.assert_allclose(states.features(0)[0], belief_blocks(first, 4), atol=1e-6)
    # Kept fraction: every state of the episode at keep=1.
    assert len(states) > 5


def test_states_repeat_under_a_seed(states):
    again = collect_completion_states(MAPS, block=4, keep=0.5, seed=3)
    np.testing.assert_array_equal(again.known, states.known)
    np.testing.assert_array_equal(again.map_index, states.map_index)


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="one size"):
        collect_completion_states([MAPS[0], generate_dungeon(0, 160, 128)])
    with pytest.raises(ValueError, match="keep"):
        collect_completion_states(MAPS, keep=0.0)
    with pytest.raises(ValueError, match="block"):
        collect_completion_states(MAPS, block=16)


@pytest.mark.slow
def test_a_short_fit_lowers_the_loss_on_its_states(states):
    torch.manual_seed(0)
    net = MapCompletionNet(MapCompletionConfig(width=8))
    before = completion_loss(net, states)
    steps = []
    config = CompletionTrainingConfig(steps=150, batch_size=4, crop=32, margin=4, lr=3e-3)
    fitted = train_map_completion(states, config, net, callback=lambda step, loss: steps.append(step))
    assert fitted is net and not net.training and steps == [100, 150]
    assert completion_loss(net, states) < 0.7 * before


def test_a_network_of_another_block_size_is_refused(states):
    with pytest.raises(ValueError, match="5-px blocks"):
        train_map_completion(states, net=MapCompletionNet(MapCompletionConfig(block=5, width=8)))
    with pytest.raises(ValueError, match="crop"):
        train_map_completion(states, CompletionTrainingConfig(crop=24))


def test_the_app_writes_a_loadable_network(tmp_path, capsys):
    out = tmp_path / "completion.pt"
    assert main(["--out", str(out), "--count", "2", "--steps", "2", "--width", "8", "--batch-size", "2"]) == 0
    net, metadata = load_map_completion(out)
    assert net.config.width == 8 and metadata["map_count"] == 2 and metadata["states"] > 0
    assert "wrote" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["--out", str(out), "--steps", "0"])
