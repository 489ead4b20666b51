"""The example and the benchmark script run end to end on tiny budgets."""

import json
import runpy
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_example_script(tmp_path, capsys, monkeypatch):
    out = tmp_path / "policy.pt"
    monkeypatch.setattr(sys, "argv", ["train_sac.py", "--frames", "128", "--workers", "0", "--init-frames", "64",
                                      "--batch-size", "8", "--eval-maps", "1", "--out", str(out)])
    runpy.run_path(str(ROOT / "examples" / "train_sac.py"), run_name="__main__")
    printed = capsys.readouterr().out
    assert "frames" in printed and "eval: success" in printed and out.is_file()


@pytest.mark.slow
def test_train_speed_benchmark_prints_json(capsys):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import train_speed
    finally:
        sys.path.pop(0)
    train_speed.main(["--preset", "smoke", "--seconds", "1", "--update-seconds", "1",
                      "--override", "model.embed_dim=16", "--override", "model.num_layers=1"])
    line = capsys.readouterr().out.strip().splitlines()[-1]
    result = json.loads(line)
    assert result["preset"] == "smoke" and result["collect_steps_per_s"] > 0 and result["updates_per_s"] > 0
    assert result["bytes_per_transition"] > 0
