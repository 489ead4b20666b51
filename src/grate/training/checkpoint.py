"""Training checkpoints: the learner's full state, for exact resume.

**Training checkpoint** ``out_dir/checkpoints/ckpt_<frames>.pt`` (``torch.save`` of a dict,
written to a temporary file in the same folder, flushed to disk and moved into place with
:func:`os.replace`, so a crash never leaves a truncated checkpoint)::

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
to the checkpoint (written to a temporary folder first, then renamed), before the checkpoint
that names it. Only the newest checkpoint keeps its buffer; the last ``keep_last``
checkpoints are kept.

**Crash safety.** At every moment of :func:`save_checkpoint` the newest ``ckpt_*.pt`` is a
complete file whose buffer folder exists: a process killed mid-write leaves only temporaries
(``.ckpt_*.pt.tmp-<pid>``, ``.buffer_*.tmp``), which the next save removes and which
:func:`list_checkpoints` never returns.

The policy-only export (``policy.pt``) and :func:`~grate.modules.policy_io.load_policy`, which
reads the actor back from either file, live in :mod:`grate.modules.policy_io`.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from grate import keys
from grate.modules.policy_io import (
    CHECKPOINT_FORMAT,
    FORMAT_VERSION,
    TMP_MARKER,
    CheckpointError,
    atomic_save,
    check_observation_layout,
    read_grate_file,
)

__all__ = [
    "INPUT_WEIGHT_SUFFIX",
    "latest_checkpoint",
    "list_checkpoints",
    "load_checkpoint",
    "save_checkpoint",
    "widen_to_context",
]

logger = logging.getLogger(__name__)

_NAME = re.compile(r"^ckpt_(\d+)\.pt$")

INPUT_WEIGHT_SUFFIX = "encoder.input.weight"
"""State-dict entries ending so are the encoders' input layers, ``(D, F)`` weights."""


# ---------------------------------------------------------------------- file handling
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
    _remove_temporaries(directory)
    name = f"{int(frames):010d}"
    buffer_name = None
    if buffer is not None:
        final = _free_name(directory, f"buffer_{name}")
        tmp = directory / f".{final.name}.tmp"
        buffer.dumps(tmp)
        os.replace(tmp, final)
        buffer_name = final.name
    payload = {
        "observation_layout": keys.OBSERVATION_LAYOUT_VERSION,  # the trainer's state names its own
        **state,
        "format": CHECKPOINT_FORMAT,
        "version": FORMAT_VERSION,
        "buffer": buffer_name,
    }
    path = atomic_save(payload, directory / f"ckpt_{name}.pt")
    _prune(directory, keep_last, keep_buffer=buffer_name)
    logger.info("checkpoint %s%s", path, f" (+ {buffer_name})" if buffer_name else "")
    return path


def _free_name(directory: Path, stem: str) -> Path:
    """``directory/stem``, or ``stem_1``, ``stem_2``, ... where it is taken: the buffer of a
    checkpoint being replaced is never removed before the new checkpoint names its own."""
    candidate, n = directory / stem, 0
    while candidate.exists():
        n += 1
        candidate = directory / f"{stem}_{n}"
    return candidate


def _remove_temporaries(directory: Path) -> None:
    """Remove what a process killed during a save left behind (never a complete file)."""
    for path in directory.glob(f".ckpt_*.pt{TMP_MARKER}*"):
        path.unlink(missing_ok=True)
    for path in directory.glob(".buffer_*.tmp"):
        shutil.rmtree(path, ignore_errors=True)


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
        CheckpointError: the file is missing, truncated or corrupted, or not a grate training
            checkpoint.
    """
    path = Path(path)
    state = read_grate_file(path, "checkpoint", map_location=map_location)
    if state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not a grate training checkpoint (format {state.get('format')!r})")
    check_observation_layout(state, source=f"checkpoint {path}")
    return state


def widen_to_context(state: Mapping[str, Any], optimisers: Mapping[str, torch.optim.Optimizer]) -> dict[str, Any]:
    """A layout-2 training state, widened to read layout 3 (the belief-context columns).

    Every encoder input weight ``(D, 6)`` (actor, critics, target critics, the warm-start
    anchor's actor) gains 4 zero columns, so each network computes exactly what it did on
    the first 6 columns; the optimisers' moment estimates of those weights gain zeros too
    (Adam then treats the new columns as never updated). ``model.node_dim`` becomes 10 and
    ``observation_layout`` 3.

    Args:
        state: a checkpoint's dict (:func:`load_checkpoint`) of observation layout 2.
        optimisers: the run's optimisers, built for the widened networks: they say which
            saved moment estimates belong to an input weight (by parameter order).

    Returns:
        A new dict; ``state`` is not modified.

    Raises:
        CheckpointError: ``state`` is not of layout 2, or its optimiser states do not line up
            with ``optimisers``.
    """
    from grate.envs.observation import CONTEXT_FEATURE_NAMES, FEATURE_NAMES

    narrow, extra = len(FEATURE_NAMES), len(CONTEXT_FEATURE_NAMES)
    if state.get("observation_layout") != keys.OBSERVATION_LAYOUT_VERSION:
        raise CheckpointError(f"only a layout-{keys.OBSERVATION_LAYOUT_VERSION} state can be widened, this one is "
                              f"layout {state.get('observation_layout')!r}")

    def widened(tensor: torch.Tensor) -> torch.Tensor:
        return torch.cat([tensor, tensor.new_zeros(*tensor.shape[:-1], extra)], dim=-1)

    def widen_entries(entries: Mapping[str, Any]) -> dict[str, Any]:
        return {k: widened(v) if k.endswith(INPUT_WEIGHT_SUFFIX) and v.shape[-1] == narrow else v
                for k, v in entries.items()}

    out = dict(state)
    out["loss"] = widen_entries(state["loss"])
    if state.get("reference_actor") is not None:
        out["reference_actor"] = widen_entries(state["reference_actor"])
    out["optimisers"] = {}
    for name, saved in state["optimisers"].items():
        if name not in optimisers:
            raise CheckpointError(f"the state's optimiser {name!r} has no counterpart in this run")
        params = [p for group in optimisers[name].param_groups for p in group["params"]]
        moments = {}
        for index, entry in saved["state"].items():
            if index >= len(params):
                raise CheckpointError(f"optimiser {name!r}: saved parameter {index} beyond the run's {len(params)}")
            shape = params[index].shape
            narrowed = (*shape[:-1], narrow) if shape and shape[-1] == narrow + extra else None
            moments[index] = {k: widened(v) if torch.is_tensor(v) and tuple(v.shape) == narrowed else v
                              for k, v in entry.items()}
        out["optimisers"][name] = {**saved, "state": moments}
    out["model"] = {**state["model"], "node_dim": narrow + extra}
    out["observation_layout"] = keys.CONTEXT_LAYOUT_VERSION
    return out
