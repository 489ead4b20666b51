"""Learning-curve plots from a run's CSV logs."""

import pytest

from grate.cli.plots import run
from grate.training.plots import plot_learning_curves, read_scalar


def _write(scalars, name, rows):
    path = scalars / f"{name}.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{s},{v}\n" for s, v in rows))


def test_plots_from_csv_logs(tmp_path):
    scalars = tmp_path / "logs" / "grate" / "scalars"
    _write(scalars, "train/episode_return", [(64, 1.0), (128, 2.0), (128, 2.5), (192, 3.0)])
    _write(scalars, "train/episode_distance", [(64, 300.0), (128, 280.0)])
    _write(scalars, "eval/distance_mean", [(128, 250.0), (256, 240.0)])
    _write(scalars, "eval/distance_std", [(128, 20.0), (256, 25.0)])
    _write(scalars, "eval_untrained/distance_mean", [(0, 900.0)])
    steps, values = read_scalar(scalars, "train/episode_return")
    assert steps.tolist() == [64, 128, 192] and values.tolist() == [1.0, 2.5, 3.0]
    out = plot_learning_curves(tmp_path, smooth=2)
    assert out == tmp_path / "learning_curves.png" and out.stat().st_size > 1000
    assert run([str(tmp_path), "--out", str(tmp_path / "c.png")]).is_file()
    summary = tmp_path / "summary.json"
    summary.write_text('{"distance_mean": 230.5}')
    assert run([str(tmp_path), "--out", str(tmp_path / "r.png"), "--reference", f"utility={summary}",
                 "--reference", "nearest=260"]).is_file()
    with pytest.raises(SystemExit, match="neither a number nor a file"):
        run([str(tmp_path), "--reference", "utility=missing.json"])


def test_missing_logs_are_reported(tmp_path):
    with pytest.raises(SystemExit, match="no CSV logs"):
        run([str(tmp_path)])


def _eval_dir(root, name, frames, distance, maps=None):
    import json

    folder = root / name
    folder.mkdir()
    options = {"model": "grate_cpu"} if frames is None else {"model": "grate_cpu", "trained_frames": frames}
    (folder / "summary.json").write_text(json.dumps({
        "distance_mean": distance, "distance_std": 100.0, "success_rate": 0.9, "planner_options": options,
        "maps": maps or {"dir": None, "count": 100, "seed": 7},
    }))
    return str(folder)


def test_evaluation_curve_from_eval_folders(tmp_path):
    folders = [_eval_dir(tmp_path, "b", 6000, 1300.0), _eval_dir(tmp_path, "a", 3000, 1500.0)]
    out = run(["--curve", *folders, "--out", str(tmp_path / "curve.png"), "--reference", "nearest=1330"])
    assert out.is_file() and out.stat().st_size > 1000
    with pytest.raises(SystemExit, match="trained_frames"):
        run(["--curve", _eval_dir(tmp_path, "c", None, 1200.0), "--out", str(tmp_path / "x.png")])
    with pytest.raises(SystemExit, match="other maps"):
        run(["--curve", folders[0], _eval_dir(tmp_path, "d", 9000, 1200.0, maps={"count": 5}),
              "--out", str(tmp_path / "y.png")])
    with pytest.raises(SystemExit, match="--out"):
        run(["--curve", *folders])
