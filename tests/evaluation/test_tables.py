import json

import pytest

from grate.cli.tables import main
from grate.evaluation.tables import (
    bar_chart,
    comparison_table,
    find_summaries,
    milestone_chart,
    milestone_table,
    summary_label,
)


def summary(planner, distance, time_s, **options):
    return {
        "planner": planner, "planner_options": {"temperature": 0.0, **options}, "n_maps": 200,
        "success_rate": 0.995, "distance_mean": distance, "distance_std": distance / 4, "steps_mean": 60.0,
        "time_mean_s": time_s, "time_std_s": time_s / 5, "velocity_mean_mps": 1.1,
        "heading_change_mean_deg": 35.0, "wall_time_s": 50.0,
    }


def test_labels():
    assert summary_label(summary("nearest", 1, 1)) == "nearest"
    assert summary_label(summary("utility", 1, 1, decay=0.01)) == "utility (decay=0.01)"
    assert summary_label({**summary("utility", 1, 1), "label": "mine"}) == "mine"


def test_comparison_table_rows_and_ratios():
    table = comparison_table([summary("nearest", 1000.0, 100.0), summary("utility", 900.0, 80.0, decay=0.01)])
    lines = table.strip().splitlines()
    assert len(lines) == 4 and lines[0].startswith("| Planner |")
    assert lines[1].count("---") == lines[0].count("|") - 1
    assert "| nearest | 200 | 99.5 % | 1000 ± 250 | 1.00 |" in lines[2]
    assert "| utility (decay=0.01) | 200 | 99.5 % | 900 ± 225 | 0.90 | 60.0 | 80.0 ± 16.0 | 0.80 |" in lines[3]


def test_cli_merges_folders_and_draws_chart(tmp_path, capsys):
    for name, distance in [("nearest", 1000.0), ("utility", 900.0)]:
        (tmp_path / "sweep" / name).mkdir(parents=True)
        (tmp_path / "sweep" / name / "summary.json").write_text(json.dumps(summary(name, distance, 90.0)))
    assert len(find_summaries([tmp_path / "sweep"])) == 2
    out, png = tmp_path / "compare.md", tmp_path / "compare.png"
    assert main([str(tmp_path / "sweep"), "--out", str(out), "--png", str(png), "--baseline", "utility"]) == 0
    assert "| nearest |" in out.read_text() and "| 1.11 |" in out.read_text()
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main([str(tmp_path / "sweep" / "nearest")]) == 0
    assert "| nearest |" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main([str(tmp_path / "nowhere")])
    assert "nowhere" in capsys.readouterr().err


def test_milestone_table_only_for_summaries_that_record_milestones(capsys, tmp_path):
    old = summary("nearest", 1000.0, 100.0)
    assert milestone_table([old]) is None
    new = {**summary("utility", 900.0, 80.0), "distance_success_mean": 880.0, "distance_to_50pct_mean": 300.0,
           "distance_to_80pct_mean": 600.0, "distance_to_90pct_mean": 700.0, "distance_to_95pct_mean": None}
    lines = milestone_table([old, new]).strip().splitlines()
    assert lines[0].startswith("| Planner | Maps | 50 % explored (px) | 80 % explored (px)")
    assert lines[2] == "| nearest | 200 | – | – | – | – | – |"
    assert lines[3] == "| utility | 200 | 300 | 600 | 700 | – | 880 |"
    (tmp_path / "summary.json").write_text(json.dumps(new))
    png = tmp_path / "explored.png"
    assert main([str(tmp_path), "--milestones-png", str(png)]) == 0
    assert "| utility | 200 | 300 | 600 | 700 | – | 880 |" in capsys.readouterr().out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="older grate-eval"):
        milestone_chart([old], tmp_path / "none.png")


def test_bar_chart_single(tmp_path):
    assert bar_chart([summary("nearest", 1000.0, 100.0)], tmp_path / "one.png").is_file()
