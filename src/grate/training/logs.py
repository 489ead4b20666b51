"""Metric logs of a training run: the TorchRL logger, and rewinding CSV logs on resume."""

from __future__ import annotations

from pathlib import Path

__all__ = ["make_logger", "rewind_csv_logs"]


def make_logger(backend: str, exp_name: str, log_dir: Path):
    """A TorchRL logger writing to ``log_dir/exp_name``: ``"csv"`` or ``"tensorboard"``.

    Raises:
        ImportError: ``"tensorboard"`` without TensorBoard installed (names the extra).
    """
    if backend == "csv":
        from torchrl.record.loggers import CSVLogger

        return CSVLogger(exp_name=exp_name, log_dir=str(log_dir))
    if backend == "tensorboard":
        try:
            import tensorboard  # noqa: F401
        except ImportError as err:
            raise ImportError("logger=tensorboard needs TensorBoard: pip install 'grate[tensorboard]'") from err
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name=exp_name, log_dir=str(log_dir))
    raise ValueError(f"logger backend must be 'csv' or 'tensorboard', got {backend!r}")


def rewind_csv_logs(scalars_dir: Path, frames: int, groups: tuple[str, ...] = ("train", "eval")) -> None:
    """Drop the rows logged after step ``frames`` from the CSV logger's files.

    A resumed run redoes everything after its checkpoint; without this, those steps would
    appear twice in ``scalars_dir/<group>/*.csv`` (rows are ``step,value``).
    """
    for file in (f for group in groups for f in (scalars_dir / group).glob("*.csv")):
        lines = file.read_text().splitlines()
        kept = [ln for ln in lines if not ln or not ln.split(",")[0].isdigit() or int(ln.split(",")[0]) <= frames]
        if len(kept) != len(lines):
            file.write_text("".join(f"{ln}\n" for ln in kept))
