"""A regular (non-editable) install runs every app outside the source tree.

The wheel is built from a copy of the checkout and installed without dependencies into a
fresh virtual environment; the dependencies come from the test interpreter's site-packages
through a ``.pth`` file (a plain path entry: the editable install's own hooks there are not
run, so ``import grate`` can only find the wheel). Each app then runs once on a tiny setting
from an empty working directory.
"""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TINY_EVAL = ["maps.count=1", "maps.width=320", "maps.height=240", "env.max_steps=40", "progress=false"]
_IGNORED = shutil.ignore_patterns(".git", ".venv", "runs", "outputs", "multirun", "build", "*.egg-info",
                                  "__pycache__", ".hypothesis", ".pytest_cache")


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """``bin/`` of a fresh virtual environment with the grate wheel installed."""
    root = tmp_path_factory.mktemp("wheel")
    source = root / "source"
    shutil.copytree(REPO, source, symlinks=True, ignore=_IGNORED)
    wheels = root / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(wheels), str(source)], check=True, capture_output=True, timeout=300)
    (wheel,) = wheels.glob("grate-*.whl")
    env_dir = root / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "-q", str(wheel)],
                   check=True, capture_output=True, timeout=300)
    purelib = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             check=True, capture_output=True, text=True).stdout.strip()
    (Path(purelib) / "grate_test_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return env_dir / "bin"


def run_app(bin_dir: Path, app: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {key: value for key, value in os.environ.items() if key not in ("PYTHONPATH", "VIRTUAL_ENV")}
    done = subprocess.run([str(bin_dir / app), *args], cwd=cwd, capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, f"{app} failed:\n{done.stdout}\n{done.stderr}"
    return done


@pytest.mark.slow
def test_the_wheel_holds_the_configs_and_imports_from_its_own_folder(installed, tmp_path):
    where = subprocess.run([str(installed / "python"), "-c", "import grate, grate.cli.config as c; "
                            "print(grate.__file__); print(c.CONF_DIR)"],
                           cwd=tmp_path, check=True, capture_output=True, text=True).stdout.split()
    assert all(Path(p).is_relative_to(installed.parent) for p in where), where
    conf = Path(where[1])
    for name in ("evaluate.yaml", "explore.yaml", "train.yaml", "planner/grate.yaml", "experiment/cpu.yaml"):
        assert (conf / name).is_file(), name


@pytest.mark.slow
def test_every_app_runs_from_a_regular_install(installed, tmp_path):
    evaluated = tmp_path / "eval"
    done = run_app(installed, "grate-eval", "planner=nearest", *TINY_EVAL, f"out_dir={evaluated}", cwd=tmp_path)
    assert "| nearest | 1 |" in done.stdout

    explored = tmp_path / "explore"
    done = run_app(installed, "grate-explore", "planner=utility", *TINY_EVAL, f"out_dir={explored}", cwd=tmp_path)
    assert any(line.startswith("map ") for line in done.stdout.splitlines()) and list((explored / "gifs").glob("*.gif"))

    # The shipped policy is package data too.
    learned = tmp_path / "learned"
    run_app(installed, "grate-eval", "planner=grate", *TINY_EVAL, f"out_dir={learned}", cwd=tmp_path)
    assert json.loads((learned / "summary.json").read_text())["n_maps"] == 1

    run_app(installed, "grate-tables", str(evaluated / "summary.json"), str(learned / "summary.json"), cwd=tmp_path)

    trained = tmp_path / "train"
    run_app(installed, "grate-train", "experiment=smoke", "progress=false", "total_frames=64", "algorithm.init_frames=32",
            "model.embed_dim=16", "model.num_layers=1", "eval.map_count=1", "checkpoint.every_frames=0",
            f"out_dir={trained}", cwd=tmp_path)
    assert json.loads((trained / "train_summary.json").read_text())["counters"]["frames"] == 64

    plots = tmp_path / "plots"
    run_app(installed, "grate-plots", str(trained), "--out", str(plots / "curves.png"), cwd=tmp_path)
    assert (plots / "curves.png").is_file()

    policy = str(trained / "policy.pt")
    run_app(installed, "grate-average", str(tmp_path / "mean.pt"), policy, policy, cwd=tmp_path)
    assert (tmp_path / "mean.pt").is_file()
