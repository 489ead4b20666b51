"""The map-completion network: its input, its shapes on any map size, and its file."""

import numpy as np
import pytest
import torch

from grate.modules.map_completion import (
    STRIDE,
    MapCompletionConfig,
    MapCompletionNet,
    belief_blocks,
    load_map_completion,
    save_map_completion,
)
from grate.modules.policy_io import CheckpointError, CheckpointMismatchError


def test_blocks_hold_the_fractions_of_each_kind_and_mark_the_padding():
    belief = np.zeros((10, 13), np.uint8)
    belief[0:4, 0:4] = 1
    belief[0:2, 4:8] = 2
    blocks = belief_blocks(belief, 4)
    assert blocks.shape == (4, STRIDE, STRIDE) and blocks.dtype == np.float32
    free, occupied, unknown, inside = blocks
    assert free[0, 0] == 1 and occupied[0, 1] == 0.5 and unknown[0, 1] == 0.5
    # 13 px = 3 full blocks and one with a single column inside the map; 10 px = 2 and a half.
    assert inside[0, :4].tolist() == [1, 1, 1, 0.25] and inside[:, 4:].max() == 0
    assert inside[:4, 0].tolist() == [1, 1, 0.5, 0]
    np.testing.assert_allclose(free + occupied + unknown, inside)


@pytest.mark.parametrize("shape", [(37, 53), (64, 64), (240, 320)])
def test_one_probability_per_block_of_any_map(shape):
    torch.manual_seed(0)
    net = MapCompletionNet(MapCompletionConfig(block=4, width=8)).eval()
    probs = net.free_probability(np.zeros(shape, np.uint8))
    assert probs.shape == (-(-shape[0] // 4), -(-shape[1] // 4))
    assert ((probs > 0) & (probs < 1)).all()


def test_file_round_trip_keeps_weights_and_metadata(tmp_path):
    torch.manual_seed(1)
    net = MapCompletionNet(MapCompletionConfig(block=5, width=8))
    path = save_map_completion(net, tmp_path / "c.pt", {"states": 3})
    loaded, metadata = load_map_completion(path)
    assert loaded.config == net.config and metadata == {"states": 3} and not loaded.training
    belief = np.random.default_rng(0).integers(0, 3, (50, 60)).astype(np.uint8)
    np.testing.assert_array_equal(loaded.free_probability(belief), net.eval().free_probability(belief))


def test_files_of_another_kind_or_size_fail_with_the_file_named(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        load_map_completion(tmp_path / "missing.pt")
    torch.save({"format": "grate-policy-v1"}, tmp_path / "policy.pt")
    with pytest.raises(CheckpointError, match="policy.pt is not a map-completion file"):
        load_map_completion(tmp_path / "policy.pt")
    path = save_map_completion(MapCompletionNet(MapCompletionConfig(width=8)), tmp_path / "c.pt")
    payload = torch.load(path, weights_only=False)
    payload["config"]["width"] = 16
    torch.save(payload, path)
    with pytest.raises(CheckpointMismatchError, match="c.pt does not fit the model: .*shape mismatches"):
        load_map_completion(path)
