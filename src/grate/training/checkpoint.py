"""Training checkpoints and the policy-only export.

**Training checkpoint** ``out_dir/checkpoints/ckpt_<frames>.pt`` (``torch.save`` of a dict,
written to a temporary file in the same folder and moved into place with :func:`os.replace`,
so a crash never leaves a truncated checkpoint)::

    format, version      "grate-train-checkpoint", 1
    config               the resolved training config (plain containers)
    model                the model config (dataclass fields; ``encoder`` picks the class)
    loss                 DiscreteSACLoss.state_dict(): actor, critics, target critics, log-alpha
    target_updater       HardUpdate.state_dict() (copy counter)
    optimisers           {"actor", "critic", "alpha"}: Adam state dicts
    counters             frames, updates, episodes, batches, ... (see Trainer)
    eval_history         one entry per evaluation: frames, updates, summary metrics
    rng                  python, numpy and torch generator states
    collection_policy    CollectionPolicy buffers (warm-up state)
    buffer               name of the replay-buffer folder beside the checkpoint, or None

The replay buffer is saved with TorchRL's ``buffer.dumps`` into ``buffer_<frames>/`` next
to the checkpoint (written to a temporary folder first, then renamed). Only the newest
checkpoint keeps its buffer; the last ``keep_last`` checkpoints are kept.

**Policy export** ``out_dir/policy.pt`` (and ``policy_best.pt``)::

    format, version      "grate-policy", 1
    model                the model config (dataclass fields)
    state_dict           the actor's state_dict (CPU tensors)
    metadata             frames, updates, env observation layout, ...

:func:`load_policy` rebuilds the actor from either file and returns a greedy planner.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import re
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from grate import keys
from grate.planners.base import Planner

__all__ = [
    "CHECKPOINT_FORMAT",
    "POLICY_FORMAT",
    "CheckpointError",
    "CheckpointMismatchError",
    "GreedyPolicy",
    "atomic_save",
    "check_model_config",
    "check_state_dict",
    "export_policy",
    "latest_checkpoint",
    "list_checkpoints",
    "load_checkpoint",
    "load_policy",
    "save_checkpoint",
]

logger = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "grate-train-checkpoint"
POLICY_FORMAT = "grate-policy"
VERSION = 1
_ACTOR_PREFIX = "actor_network_params."
_NAME = re.compile(r"^ckpt_(\d+)\.pt$")


class CheckpointError(RuntimeError):
    """A checkpoint file is missing, unreadable or not a grate checkpoint."""


class CheckpointMismatchError(CheckpointError, ValueError):
    """A checkpoint does not fit the configured model (the message names the differences)."""


# ---------------------------------------------------------------------- file handling
def atomic_save(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save(obj)`` to a temporary file beside ``path``, then :func:`os.replace`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def list_checkpoints(directory: str | os.PathLike) -> list[Path]:
    """Checkpoints in ``directory``, oldest (fewest frames) first."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in directory.iterdir() if (m := _NAME.match(p.name))]
    return [p for _, p in sorted(found)]


def latest_checkpoint(directory: str | os.PathLike) -> Path | None:
    """The newest checkpoint in ``directory``, or None."""
    found = list_checkpoints(directory)
    return found[-1] if found else None


def save_checkpoint(
    directory: str | os.PathLike,
    state: Mapping[str, Any],
    *,
    frames: int,
    buffer: Any | None = None,
    keep_last: int = 3,
) -> Path:
    """Write ``state`` as ``directory/ckpt_<frames>.pt``, the buffer beside it, and prune.

    Args:
        directory: checkpoint folder (created).
        state: the checkpoint entries (see the module docstring).
        frames: collected frames, part of the file name.
        buffer: a TorchRL replay buffer to save with ``dumps`` (None: no buffer).
        keep_last: checkpoints kept; older ones, and buffers of all but the newest, go.

    Returns:
        The checkpoint path.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    name = f"{int(frames):010d}"
    buffer_name = None
    if buffer is not None:
        final, tmp = directory / f"buffer_{name}", directory / f".buffer_{name}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        buffer.dumps(tmp)
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
        buffer_name = final.name
    payload = {**state, "format": CHECKPOINT_FORMAT, "version": VERSION, "buffer": buffer_name}
    path = atomic_save(payload, directory / f"ckpt_{name}.pt")
    _prune(directory, keep_last, keep_buffer=buffer_name)
    logger.info("checkpoint %s%s", path, f" (+ {buffer_name})" if buffer_name else "")
    return path


def _prune(directory: Path, keep_last: int, keep_buffer: str | None) -> None:
    checkpoints = list_checkpoints(directory)
    for old in checkpoints[: max(0, len(checkpoints) - max(1, int(keep_last)))]:
        old.unlink(missing_ok=True)
    for folder in directory.glob("buffer_*"):
        if folder.is_dir() and folder.name != keep_buffer:
            shutil.rmtree(folder, ignore_errors=True)


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a training checkpoint written by :func:`save_checkpoint`.

    Raises:
        CheckpointError: the file is missing or not a grate training checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} not found")
    try:
        state = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as err:  # noqa: BLE001 - any unpickling failure means the same thing
        raise CheckpointError(f"{path} could not be read as a checkpoint: {err}") from err
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not a grate training checkpoint (format {state.get('format')!r})"
                              if isinstance(state, dict) else f"{path} is not a grate training checkpoint")
    return state


# ------------------------------------------------------------------------- matching
def _as_dict(model: Any) -> dict[str, Any]:
    if dataclasses.is_dataclass(model) and not isinstance(model, type):
        return dataclasses.asdict(model)
    return dict(model)


def check_model_config(saved: Mapping[str, Any], current: Any, *, source: str = "checkpoint") -> None:
    """Raise :class:`CheckpointMismatchError` naming every model-config field that differs.

    Args:
        saved: the model config stored in the file (a mapping).
        current: the configured model (dataclass or mapping).
        source: how to name the file in the message.
    """
    saved, current = dict(saved), _as_dict(current)
    absent = "<absent>"
    diffs = [
        f"model.{k} (saved {saved.get(k, absent)!r}, configured {current.get(k, absent)!r})"
        for k in sorted(set(saved) | set(current))
        # The label does not change the networks.
        if k != "name" and saved.get(k, absent) != current.get(k, absent)
    ]
    if diffs:
        raise CheckpointMismatchError(
            f"the {source} was written for a different model; mismatching keys: " + ", ".join(diffs)
            + ". Use the model settings of the run that wrote it (or a fresh out_dir)."
        )


def check_state_dict(saved: Mapping[str, torch.Tensor], module: torch.nn.Module, *, source: str = "checkpoint") -> None:
    """Raise :class:`CheckpointMismatchError` naming missing, unexpected and reshaped entries."""
    current = module.state_dict()
    missing = sorted(set(current) - set(saved))
    unexpected = sorted(set(saved) - set(current))
    shapes = [
        f"{k}: {source} {tuple(saved[k].shape)} vs model {tuple(current[k].shape)}"
        for k in sorted(set(saved) & set(current))
        if hasattr(saved[k], "shape") and tuple(saved[k].shape) != tuple(current[k].shape)
    ]
    if missing or unexpected or shapes:

        def head(items: list[str]) -> str:
            return ", ".join(items[:5]) + (f", ... ({len(items)} in all)" if len(items) > 5 else "")

        parts = []
        if missing:
            parts.append(f"missing keys {head(missing)}")
        if unexpected:
            parts.append(f"unexpected keys {head(unexpected)}")
        if shapes:
            parts.append(f"shape mismatches {head(shapes)}")
        raise CheckpointMismatchError(f"the {source} does not fit the model: " + "; ".join(parts))


# ------------------------------------------------------------------------ the policy
class GreedyPolicy(Planner):
    """A learned actor as a greedy planner: the argmax of its masked distribution.

    Runs the actor under ``ExplorationType.DETERMINISTIC`` whatever the caller's
    interaction type, so it is greedy inside collectors and ``env.rollout`` alike.

    Args:
        actor: the probabilistic actor (:func:`grate.modules.make_actor`).
        model_config: its model config (kept for :meth:`options` and re-export).
        source: where it was loaded from (for :meth:`options`).
    """

    def __init__(self, actor: TensorDictModuleBase, model_config: Any = None, source: str | None = None) -> None:
        super().__init__()
        self.actor = actor
        self.model_config = model_config
        self.source = source
        self.in_keys = list(actor.in_keys)
        self.out_keys = [keys.ACTION, keys.LOGITS]

    def options(self) -> dict[str, Any]:
        name = getattr(self.model_config, "name", None)
        return {k: v for k, v in (("model", name), ("checkpoint", self.source)) if v is not None}

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return self.actor(tensordict)


def export_policy(
    path: str | os.PathLike, actor: torch.nn.Module, model_config: Any, *, metadata: Mapping[str, Any] | None = None
) -> Path:
    """Write the policy-only file (see the module docstring), atomically."""
    payload = {
        "format": POLICY_FORMAT,
        "version": VERSION,
        "model": _as_dict(model_config),
        "state_dict": {k: v.detach().cpu().clone() for k, v in actor.state_dict().items()},
        "metadata": dict(metadata or {}),
    }
    return atomic_save(payload, path)


def load_policy(path: str | os.PathLike, *, model: Any = None, greedy: bool = True) -> Any:
    """Rebuild the actor saved in ``path`` (a ``policy.pt`` export or a training checkpoint).

    Args:
        path: the file.
        model: expected model config (preset name, mapping or dataclass); a mismatch raises.
            None: use the file's.
        greedy: wrap the actor in :class:`GreedyPolicy` (else return the bare
            :class:`~torchrl.modules.ProbabilisticActor`).

    Raises:
        CheckpointError: the file is missing or of an unknown format.
        CheckpointMismatchError: ``model`` differs from the file's model, or the weights do
            not fit it.

    Examples:
        >>> planner = load_policy("runs/cpu/policy.pt")  # doctest: +SKIP
        >>> from grate.evaluation import evaluate_planner  # doctest: +SKIP
    """
    from grate.modules import make_actor, model_config

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"policy file {path} not found")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # noqa: BLE001
        raise CheckpointError(f"{path} could not be read: {err}") from err
    fmt = payload.get("format") if isinstance(payload, dict) else None
    if fmt == POLICY_FORMAT:
        state_dict = payload["state_dict"]
    elif fmt == CHECKPOINT_FORMAT:
        state_dict = {k[len(_ACTOR_PREFIX):]: v for k, v in payload["loss"].items() if k.startswith(_ACTOR_PREFIX)}
    else:
        raise CheckpointError(f"{path} is neither a grate policy export nor a training checkpoint (format {fmt!r})")
    saved = payload["model"]
    if model is not None:
        check_model_config(saved, model_config(model), source=f"policy file {path.name}")
    cfg = model_config(dict(saved))
    actor = make_actor(cfg)
    check_state_dict(state_dict, actor, source=f"policy file {path.name}")
    actor.load_state_dict(state_dict)
    actor.eval()
    return GreedyPolicy(actor, cfg, source=str(path)) if greedy else actor
