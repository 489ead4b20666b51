"""benchmarks/soak.py: the short soak (200 episodes) and its checks."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
MAPS = ROOT.parent / "shared" / "maps" / "dungeon" / "test"


@pytest.fixture()
def soak(monkeypatch):
    # Kept on the path for the ParallelEnv workers, which import the script's env factory.
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    monkeypatch.syspath_prepend(str(ROOT))
    import soak

    return soak


def test_symmetry_check_finds_a_one_way_edge(soak):
    neighbours = np.array([[1, 2], [0, 0], [0, 0]])
    assert soak.table_symmetric(neighbours, np.array([2, 1, 1]))
    assert not soak.table_symmetric(neighbours, np.array([2, 1, 0]))  # 0 -> 2 without 2 -> 0
    assert not soak.table_symmetric(np.array([[0, 1], [0, 0]]), np.array([1, 1]))  # a self-loop


def test_memory_slope_leaves_out_the_warm_up(soak):
    samples = [(0, 100.0), (100, 180.0), (200, 181.0), (300, 182.0)]
    assert soak.slope_per_1000(samples, warmup=100) == pytest.approx(10.0)
    assert soak.slope_per_1000(samples[:1], warmup=0) is None


@pytest.mark.slow
def test_short_soak_has_no_crash_and_no_violation(soak, capsys):
    args = ["--episodes", "200", "--max-steps", "8", "--rebuild-every", "20", "--maps", str(MAPS)]
    result = soak.main(args)
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == result
    assert result["episodes"] == 200 and result["crashes"] == 0, result["errors"]
    assert result["invariant_violations"] == 0, result["errors"]
    assert result["rebuild_comparisons"] > 0 and result["checks"] > result["steps"]
    assert all(count > 0 for count in result["episodes_per_variant"].values())
    assert result["benchmark_maps"] == MAPS.is_dir()
    for key in ("rss_mb_start", "rss_mb_max", "rss_mb_end"):
        assert result[key] > 0
    assert result["rss_mb_start"] <= result["rss_mb_max"] and result["rss_mb_end"] <= result["rss_mb_max"]
