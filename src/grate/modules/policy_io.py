"""Policy files: the policy-only export, reading an actor back, and the greedy wrapper.

**Policy export** ``policy.pt`` (``torch.save`` of a dict, written atomically)::

    format, version      "grate-policy", 1
    observation_layout   the version of the node-feature layout it was trained on (2, or 3
                         with the belief context; fixed by the model's ``node_dim``,
                         :func:`~grate.envs.observation.layout_version_of_width`)
    model                the model config (dataclass fields)
    state_dict           the actor's state_dict (CPU tensors)
    metadata             frames, updates, env observation layout, ...

:func:`load_policy` rebuilds the actor from such a file, or from the actor entries of a
training checkpoint (format ``"grate-train-checkpoint"``, written by the trainer),
and by default wraps it in :class:`GreedyPolicy`. :func:`average_policies` writes the
weighted mean of several such files' actors of one model as a policy export (weight
averaging of policies fine-tuned from one parent, a "model soup").

Examples:
    >>> from grate.modules import make_actor, model_config
    >>> cfg = model_config("grate_cpu")
    >>> export_policy("policy.pt", make_actor(cfg), cfg)  # doctest: +SKIP
    >>> planner = load_policy("policy.pt")  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import math
import os
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from grate import keys

__all__ = [
    "CHECKPOINT_FORMAT",
    "FORMAT_VERSION",
    "POLICY_FORMAT",
    "CheckpointError",
    "CheckpointMismatchError",
    "GreedyPolicy",
    "atomic_save",
    "average_policies",
    "check_model_config",
    "check_observation_layout",
    "check_state_dict",
    "export_policy",
    "load_policy",
    "model_layout_version",
    "policy_model",
    "read_grate_file",
]

POLICY_FORMAT = "grate-policy"
CHECKPOINT_FORMAT = "grate-train-checkpoint"
FORMAT_VERSION = 1
# The actor's entries in a training checkpoint's DiscreteSACLoss state dict.
_ACTOR_PREFIX = "actor_network_params."


class CheckpointError(RuntimeError):
    """A policy or checkpoint file is missing, unreadable or not a grate file."""


class CheckpointMismatchError(CheckpointError, ValueError):
    """A file does not fit the configured model (the message names the differences)."""


# atomic_save's temporary file beside ``name``: ``.<name>.tmp-<pid>`` (checkpoint.py removes
# the ones a killed process left behind).
TMP_MARKER = ".tmp-"


def atomic_save(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save(obj)`` to a temporary file beside ``path``, flushed to disk, then
    :func:`os.replace`, so a crash (even a SIGKILL or a power cut) never leaves a truncated
    file under ``path``: it holds either the previous or the new content."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}{TMP_MARKER}{os.getpid()}")
    try:
        with tmp.open("wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def _fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable (a no-op where folders cannot be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# torch.save writes a zip archive; files of torch < 1.6 are a pickle stream.
_ZIP_MAGIC = b"PK\x03\x04"
_PICKLE_MAGIC = b"\x80"


def read_grate_file(path: str | os.PathLike, what: str, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a file written by ``torch.save``, with one-line errors for the usual mistakes.

    Args:
        path: the file.
        what: what the user passed it as, for the messages (``"policy file"``, ``"checkpoint"``).
        map_location: where tensors go.

    Returns:
        The stored dict (its ``format`` is not checked here).

    Raises:
        CheckpointError: the file is missing, is empty, is not a ``torch.save`` file (a text
            file, an image, ...), is truncated or corrupted, or does not hold a dict.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{what} {path} not found" + (" (it is a folder)" if path.is_dir() else ""))
    with path.open("rb") as f:
        head = f.read(4)
    if not head:
        raise CheckpointError(f"{what} {path} is empty")
    if head.startswith(_ZIP_MAGIC):
        if not zipfile.is_zipfile(path):
            raise CheckpointError(f"{what} {path} is truncated or corrupted (an incomplete torch.save archive)")
    elif not head.startswith(_PICKLE_MAGIC):
        raise CheckpointError(f"{path} is not a {what}: it was not written by torch.save "
                              "(a text file or another kind of file?)")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as err:  # noqa: BLE001 - any unpickling failure means the same thing
        detail = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(f"{what} {path} is truncated or corrupted ({detail})") from err
    if not isinstance(payload, dict):
        raise CheckpointError(f"{what} {path} is not a grate file (it holds a {type(payload).__name__})")
    return payload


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


class GreedyPolicy(TensorDictModuleBase):
    """A learned actor as a greedy planner: the argmax of its masked distribution.

    Runs the actor under ``ExplorationType.DETERMINISTIC`` whatever the caller's
    interaction type, so it is greedy inside collectors and ``env.rollout`` alike.

    Args:
        actor: the probabilistic actor (:func:`grate.modules.make_actor`).
        model_config: its model config (kept for :meth:`options` and re-export).
        source: where it was loaded from (for :meth:`options`).
        trained_frames: env frames its training collected, warm start included (from the
            file's metadata; None where the file does not say).

    **Shapes:** reads the observation with batch dims ``(*B)``; writes ``action`` ``(*B)`` and
    ``logits`` ``(*B, K)``.
    """

    def __init__(self, actor: TensorDictModuleBase, model_config: Any = None, source: str | None = None,
                 trained_frames: int | None = None) -> None:
        super().__init__()
        self.actor = actor
        self.model_config = model_config
        self.source = source
        self.trained_frames = trained_frames
        self.in_keys = list(actor.in_keys)
        self.out_keys = [keys.ACTION, keys.LOGITS]

    @property
    def observation_layout(self) -> int:
        """The observation layout its network reads (:func:`model_layout_version`)."""
        if self.model_config is None:
            return keys.OBSERVATION_LAYOUT_VERSION
        return model_layout_version(self.model_config)

    def options(self) -> dict[str, Any]:
        """The model preset, the file it came from and its training frames (written into
        evaluation summaries)."""
        name = getattr(self.model_config, "name", None)
        items = (("model", name), ("checkpoint", self.source), ("trained_frames", self.trained_frames))
        return {k: v for k, v in items if v is not None}

    def extra_repr(self) -> str:
        return ", ".join(f"{name}={value!r}" for name, value in self.options().items())

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return self.actor(tensordict)


def model_layout_version(model: Any) -> int:
    """The observation layout a model reads, fixed by its ``node_dim`` (a config dataclass
    or mapping; :func:`~grate.envs.observation.layout_version_of_width`)."""
    from grate.envs.observation import layout_version_of_width

    node_dim = model.get("node_dim") if isinstance(model, Mapping) else getattr(model, "node_dim")
    return layout_version_of_width(int(node_dim))


def check_observation_layout(payload: Mapping[str, Any], *, source: str, expected: int | None = None) -> int:
    """Refuse a file whose networks were trained on a node-feature layout this grate does
    not emit, or on another layout than ``expected``; returns the file's layout.

    Files written before the layout was recorded hold layout 1 (absolute coordinates).

    Raises:
        CheckpointMismatchError: naming both layouts.
    """
    saved = int(payload.get("observation_layout", 1))
    emitted = keys.EMITTED_LAYOUT_VERSIONS
    if saved not in emitted:
        raise CheckpointMismatchError(
            f"{source} was trained on observation layout {saved}, but this grate's env emits layouts "
            f"{emitted[0]} and {emitted[1]} (see grate.envs.observation); retrain or use a matching grate version"
        )
    if expected is not None and saved != expected:
        raise CheckpointMismatchError(
            f"{source} was trained on observation layout {saved}, but this run's env emits layout {expected} "
            "(env.layout.context and model.node_dim choose it)")
    return saved


def export_policy(
    path: str | os.PathLike, actor: torch.nn.Module, model_config: Any, *, metadata: Mapping[str, Any] | None = None
) -> Path:
    """Write the policy-only file (see the module docstring), atomically."""
    payload = {
        "format": POLICY_FORMAT,
        "version": FORMAT_VERSION,
        "observation_layout": model_layout_version(model_config),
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
    """
    from grate.modules.actor_critic import make_actor, model_config

    path = Path(path)
    payload = _read_policy_payload(path)
    state_dict = _actor_state_dict(payload)
    saved = payload["model"]
    if model is not None:
        check_model_config(saved, model_config(model), source=f"policy file {path.name}")
    cfg = model_config(dict(saved))
    actor = make_actor(cfg)
    check_state_dict(state_dict, actor, source=f"policy file {path.name}")
    actor.load_state_dict(state_dict)
    actor.eval()
    if not greedy:
        return actor
    return GreedyPolicy(actor, cfg, source=str(path), trained_frames=_trained_frames(payload))


def average_policies(
    paths: Sequence[str | os.PathLike], out: str | os.PathLike, *, weights: Sequence[float] | None = None
) -> Path:
    """Write the weighted mean of the actors in ``paths`` as a policy export at ``out``.

    Averaging weights is meaningful for actors fine-tuned from one parent (they stay near it,
    so the mean is a policy of its own, a "model soup", which can beat each of them); for
    actors trained apart it is not, and nothing here can tell the two apart.

    Args:
        paths: policy exports or training checkpoints of one model (at least one).
        out: the policy export to write (atomically).
        weights: one non-negative weight per file, not all zero (normalised); None: equal.

    Returns:
        ``out`` as a Path. Its metadata names the files (``averaged_from``, by name) and the
        normalised ``weights``.

    Raises:
        CheckpointError: a file is missing, unreadable or of an unknown format.
        CheckpointMismatchError: a file holds another model or other weights than the first
            (named), or an integer entry (a counter) differs between files.
        ValueError: no file, or bad ``weights``.
    """
    from grate.modules.actor_critic import make_actor, model_config

    paths = [Path(p) for p in paths]
    if not paths:
        raise ValueError("average_policies needs at least one policy file")
    if weights is None:
        weights = [1.0] * len(paths)
    weights = [float(w) for w in weights]
    if len(weights) != len(paths):
        raise ValueError(f"{len(weights)} weights for {len(paths)} policy files")
    if any(not math.isfinite(w) or w < 0 for w in weights) or sum(weights) == 0:
        raise ValueError(f"weights must be finite, non-negative and not all zero, got {weights}")
    total = sum(weights)
    weights = [w / total for w in weights]
    payloads = [_read_policy_payload(p) for p in paths]
    model = payloads[0]["model"]
    reference = make_actor(model_config(dict(model)))
    states = []
    for path, payload in zip(paths, payloads):
        check_model_config(payload["model"], model, source=f"policy file {path.name} (against {paths[0].name})")
        state = _actor_state_dict(payload)
        check_state_dict(state, reference, source=f"policy file {path.name}")
        states.append(state)
    mean = {}
    for name, first in states[0].items():
        if torch.is_floating_point(first):
            mean[name] = sum(w * s[name].to(torch.float64) for w, s in zip(weights, states)).to(first.dtype)
            continue
        for path, state in zip(paths[1:], states[1:]):
            if not torch.equal(state[name], first):
                raise CheckpointMismatchError(
                    f"policy file {path.name} differs from {paths[0].name} in the integer entry {name}, "
                    "which cannot be averaged")
        mean[name] = first.clone()
    reference.load_state_dict(mean)
    metadata = {"averaged_from": [p.name for p in paths], "weights": weights}
    return export_policy(out, reference, model, metadata=metadata)


def _actor_state_dict(payload: Mapping[str, Any]) -> dict[str, torch.Tensor]:
    """The actor's state_dict of a checked payload (policy export or training checkpoint)."""
    if payload["format"] == POLICY_FORMAT:
        return dict(payload["state_dict"])
    return {k[len(_ACTOR_PREFIX):]: v for k, v in payload["loss"].items() if k.startswith(_ACTOR_PREFIX)}


def _trained_frames(payload: Mapping[str, Any]) -> int | None:
    """Frames collected in training (SAC + warm start) according to the file, if it says."""
    if payload.get("format") == CHECKPOINT_FORMAT:
        counters = payload.get("counters", {})
        return int(counters.get("frames", 0)) + int(counters.get("bc_frames", 0))
    metadata = payload.get("metadata", {})
    if "bc_frames" not in metadata:
        return None
    return int(metadata.get("frames", 0)) + int(metadata["bc_frames"])


def _read_policy_payload(path: Path) -> dict[str, Any]:
    """The dict of a policy export or training checkpoint, its format and layout checked."""
    payload = read_grate_file(path, "policy file")
    fmt = payload.get("format")
    if fmt not in (POLICY_FORMAT, CHECKPOINT_FORMAT):
        raise CheckpointError(f"{path} is neither a grate policy export nor a training checkpoint (format {fmt!r})")
    saved = check_observation_layout(payload, source=str(path))
    entries = ("state_dict", "model") if fmt == POLICY_FORMAT else ("loss", "model")
    missing = [name for name in entries if not isinstance(payload.get(name), Mapping)]
    if missing:
        raise CheckpointError(f"{path} is corrupted: its {' and '.join(missing)} entr{'ies are' if len(missing) > 1 else 'y is'} "
                              "missing")
    try:
        read = model_layout_version(payload["model"])
    except (TypeError, ValueError) as error:
        raise CheckpointError(f"{path} is corrupted: its model entry {error}") from None
    if read != saved:
        raise CheckpointError(f"{path} is corrupted: it records observation layout {saved}, but its model reads "
                              f"layout {read}")
    return payload


def policy_model(path: str | os.PathLike) -> Any:
    """The model config of the actor stored in a policy export or training checkpoint.

    Raises:
        CheckpointError: as :func:`load_policy`.
    """
    from grate.modules.actor_critic import model_config

    return model_config(dict(_read_policy_payload(Path(path))["model"]))
