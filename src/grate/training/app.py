"""``grate-train``: the Hydra training app (discrete SAC, optional behaviour-cloning warm start).

Usage::

    grate-train experiment=smoke out_dir=runs/smoke          # < 3 min on a laptop
    grate-train experiment=cpu out_dir=runs/cpu              # a few hours on 2 CPU cores
    grate-train experiment=cpu out_dir=runs/cpu resume=true  # continue from the newest checkpoint
    grate-train experiment=paper collector=ray collector.address=auto out_dir=runs/paper
    grate-train model=ariadne algorithm.batch_size=64 collector.workers=4 logger=tensorboard
    python -m grate.training.plots runs/cpu                  # learning curves -> PNG

**Configuration.** ``conf/train.yaml`` with the groups ``env/`` (default, small), ``model/``
(grate, grate_cpu, ariadne), ``algorithm/`` (sac), ``collector/`` (local, single, ray),
``replay_buffer/`` (tensor, memmap), ``logger/`` (csv, tensorboard) and ``experiment/``
(smoke, cpu, paper). Every section is typed: the YAML files inherit ``train_schema``, a
structured config generated from :class:`~grate.training.config.TrainConfig` (the ``env``
section from :class:`~grate.envs.ExplorationEnvConfig`, so its defaults never drift from the
library's); a misspelt or mistyped override (``algorithm.batch_sise=64``,
``algorithm.batch_size=abc``) fails with the key's name. The model group's keys are checked
the same way, its values by :func:`grate.modules.model_config`.

**Outputs** in ``out_dir`` (default ``outputs/train/<date>/<time>``): ``checkpoints/``
(``ckpt_<frames>.pt`` and the newest replay buffer), ``policy.pt`` (latest actor, for
``grate.training.load_policy``), ``policy_best.pt`` (best evaluation), ``logs/`` (CSV or
TensorBoard, metrics ``train/...``, ``eval/...``, ``bc/...``), ``train_summary.json`` and
Hydra's ``.hydra/`` record of the config.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from omegaconf import MISSING, DictConfig

from grate import config as _config
from grate.training.config import TrainConfig, train_config
from grate.training.loop import Callback, Trainer

__all__ = ["CONF_DIR", "TrainSchema", "main", "register_configs", "run"]

logger = logging.getLogger(__name__)

TrainSchema = _config.make_schema(TrainConfig, "TrainSchema", defaults={"model": MISSING})
"""Structured config of ``conf/train.yaml`` (a typed mirror of :class:`TrainConfig`)."""


def _conf_dir() -> Path | None:
    found = _config.CONF_DIR
    return found if found is not None and (found / "train.yaml").is_file() else None


CONF_DIR: Path | None = _conf_dir()
"""The YAML configuration folder (the repository's ``conf/``), or None when absent."""


def register_configs() -> None:
    """Register ``train_schema`` and the model schemas in Hydra's ConfigStore.

    Model presets whose YAML file is absent from ``conf/model/`` are registered from
    :data:`grate.modules.MODEL_PRESETS`, so ``model=<preset>`` always resolves.
    """
    from grate.modules import MODEL_PRESETS
    from grate.modules import register_configs as register_model_configs

    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainSchema)
    register_model_configs()
    model_dir = None if CONF_DIR is None else CONF_DIR / "model"
    for name, preset in MODEL_PRESETS.items():
        if model_dir is None or not (model_dir / f"{name}.yaml").is_file():
            cs.store(group="model", name=name, node=preset)


register_configs()


def _output_dir(cfg: DictConfig, out_dir: str | os.PathLike | None) -> Path:
    if out_dir is not None:
        return Path(out_dir)
    if cfg.get("out_dir"):
        return Path(str(cfg.out_dir))
    if HydraConfig.initialized():
        return Path(HydraConfig.get().runtime.output_dir)
    raise ValueError("no output folder: set out_dir=PATH")


def run(cfg: DictConfig | Any, out_dir: str | os.PathLike | None = None, *,
        callbacks: tuple[Callback, ...] = ()) -> dict[str, Any]:
    """Train with a composed ``train`` config; returns the trainer's summary.

    Args:
        cfg: a ``conf/train.yaml`` node (from ``hydra.compose`` or ``@hydra.main``).
        out_dir: run folder; default ``cfg.out_dir`` or Hydra's run folder.
        callbacks: passed to the :class:`~grate.training.loop.Trainer`.

    Raises:
        ValueError: ``resume=true`` without an ``out_dir`` to resume from.
    """
    if cfg.get("resume") and out_dir is None and not cfg.get("out_dir"):
        raise ValueError("resume=true needs the folder of the run to continue: add out_dir=PATH")
    target = _output_dir(cfg, out_dir)
    config = train_config(cfg, out_dir=str(target))
    logger.info("training %s (model %s, %s collector, %d worker(s)) -> %s", config.run_name, config.model.name,
                config.collector.backend, config.collector.workers, target)
    return Trainer(config, out_dir=target, callbacks=callbacks).run()


@hydra.main(version_base="1.3", config_path=None if CONF_DIR is None else str(CONF_DIR), config_name="train")
def _hydra_main(cfg: DictConfig) -> None:
    run(cfg)


def main() -> None:
    """Console entry point of ``grate-train`` (Hydra parses ``sys.argv``)."""
    if CONF_DIR is None and not any(a.startswith(("--config-dir", "-cd")) for a in sys.argv[1:]):
        raise SystemExit(
            "grate-train: the conf/ folder with train.yaml was not found next to the package; "
            "run it from a source checkout (pip install -e .) or pass --config-dir PATH/conf"
        )
    _hydra_main()


if __name__ == "__main__":
    main()
