"""benchmarks/policy_speed.py on tiny budgets, with synthetic and recorded observations."""

import json
import sys
from pathlib import Path

import pytest

from grate import keys

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def policy_speed():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import policy_speed
    finally:
        sys.path.pop(0)
    return policy_speed


def test_env_source_returns_recorded_observations_in_range(policy_speed):
    batch = policy_speed.env_source(6, 0, max_nodes=320, num_slots=25, node_count=(40, 120))
    counts = batch[keys.NODE_COUNT].reshape(-1)
    assert batch.batch_size == (6,) and bool(((counts >= 40) & (counts <= 120)).all())
    # Real env states: the current node is a real node, and its valid slots match the mask.
    current = batch[keys.CURRENT_NODE].reshape(-1)
    assert bool((current < counts).all()) and bool(batch[keys.ACTION_MASK].any(-1).all())
    with pytest.raises(ValueError, match="no recorded observation has 5000-6000 nodes"):
        policy_speed.env_source(1, 0, max_nodes=320, num_slots=25, node_count=(5000, 6000))


@pytest.mark.parametrize("source, loss", [("synthetic", "shared"), ("env", "shared"), ("synthetic", "torchrl")])
def test_prints_json(policy_speed, source, loss, capsys):
    policy_speed.main(["--model", "grate_cpu", "--source", source, "--threads", "1", "--batch-sizes", "4",
                       "--forward-repeats", "3", "--sac-repeats", "1", "--sac-warmup", "0", "--min-nodes", "20",
                       "--loss", loss])
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["source"] == source and result["loss"] == loss
    assert result["forward_ms_b1"] > 0 and result["sac_update_ms_b4"] > 0


@pytest.mark.slow
def test_dense_reference_times_both_forms(policy_speed, capsys):
    policy_speed.main(["--model", "ariadne_cpu", "--threads", "1", "--batch-sizes", "4", "--forward-repeats", "3",
                       "--sac-repeats", "1", "--sac-warmup", "0", "--min-nodes", "20", "--max-real-nodes", "60",
                       "--dense-reference"])
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for name in ("forward_ms_b1", "sac_update_ms_b4"):
        assert result[name] > 0 and result[f"dense_{name}"] > 0
        assert result[f"speedup_{name}"] == round(result[f"dense_{name}"] / result[name], 2)
    with pytest.raises(SystemExit):
        policy_speed.main(["--model", "grate_cpu", "--dense-reference", "--batch-sizes"])
