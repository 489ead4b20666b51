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


class Stop(Exception):
    pass


def test_an_interrupted_fit_continues_from_its_state_as_if_never_stopped(states, tmp_path):
    config = CompletionTrainingConfig(steps=40, batch_size=2, crop=32, margin=4)
    every = dict(checkpoint_every=10, log_every=10)

    def fit(name, callback=None):
        torch.manual_seed(0)
        return train_map_completion(states, config, MapCompletionNet(MapCompletionConfig(width=8)), callback=callback,
                                    checkpoint=tmp_path / name, **every)

    def stop_at_20(step, loss):
        if step == 20:
            raise Stop

    whole = fit("whole.training")
    with pytest.raises(Stop):
        fit("cut.training", stop_at_20)
    steps = []
    resumed = fit("cut.training", lambda step, loss: steps.append(step))
    assert steps == [30, 40]
    for name, value in whole.state_dict().items():
        torch.testing.assert_close(resumed.state_dict()[name], value, rtol=0, atol=0, msg=name)
    with pytest.raises(ValueError, match="another fit: training"):
        train_map_completion(states, CompletionTrainingConfig(steps=50, batch_size=2, crop=32, margin=4),
                             MapCompletionNet(MapCompletionConfig(width=8)), checkpoint=tmp_path / "cut.training")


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
    assert not (tmp_path / "completion.pt.training").exists()  # removed once the output is written
    (tmp_path / "completion.pt.training").write_bytes(b"x")
    with pytest.raises(SystemExit):
        main(["--out", str(out), "--count", "2", "--steps", "2", "--width", "8"])
    assert "completion.pt.training holds the state of an unfinished fit: add --resume" in capsys.readouterr().err
