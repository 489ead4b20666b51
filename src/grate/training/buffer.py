"""The replay buffer of transitions and the transform that stores them compactly."""

from __future__ import annotations

import os
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.transforms import Transform

from grate import keys

__all__ = ["CompactTransitions", "make_replay_buffer", "stored_bytes_per_transition"]

# What the networks read, minus edge_mask, which is derivable from neighbours.
_COMPACT_OBS_KEYS = tuple(k for k in keys.GRAPH_IN_KEYS if k != keys.EDGE_MASK)
# Everything the env observes.
_FULL_OBS_KEYS = keys.OBSERVATION_KEYS + keys.EPISODE_INFO_KEYS


def _edge_mask(neighbours: torch.Tensor) -> torch.Tensor:
    """``(..., N, K)`` bool: True where a slot holds a real edge.

    The env fills unused slots (and padded rows) with the node's own index and never stores a
    self-loop as an edge, so a slot is real exactly when it points at another node.
    """
    n = neighbours.shape[-2]
    own = torch.arange(n, device=neighbours.device, dtype=neighbours.dtype).unsqueeze(-1)
    return neighbours != own


class CompactTransitions(Transform):
    """Replay-buffer transform: store little, give the networks everything they read.

    On ``extend`` (the inverse pass) a transition is reduced to ``action``, the ``next``
    reward and done flags, the ``extra_keys``, and the observation entries the networks read
    (:data:`grate.keys.GRAPH_IN_KEYS`) for the state and, with ``next_obs``, the next
    state; ``edge_mask`` is dropped too, because it equals ``neighbours != own index``
    (checked on every write). On ``sample`` (the forward pass) ``edge_mask`` is rebuilt. With
    ``compact=False`` the full observation is stored (still without policy outputs such as
    ``logits`` or collector metadata).

    Args:
        compact: drop the entries the networks do not read, and ``edge_mask``.
        next_obs: store the next observation (SAC needs it; behaviour cloning does not).
        extra_keys: further root entries to keep (e.g. :data:`grate.keys.EXPERT_ACTION`).

    Examples:
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100), transform=CompactTransitions())
    """

    def __init__(self, compact: bool = True, *, next_obs: bool = True, extra_keys: Sequence[str] = ()):
        super().__init__(in_keys=[], out_keys=[])
        self.compact = bool(compact)
        self.next_obs = bool(next_obs)
        self.extra_keys = tuple(extra_keys)
        obs = _COMPACT_OBS_KEYS if self.compact else _FULL_OBS_KEYS
        self.stored_keys: list = [*keys.TRANSITION_KEYS, *self.extra_keys, *obs]
        self.stored_keys += [("next", k) for k in keys.NEXT_TRANSITION_KEYS]
        if self.next_obs:
            self.stored_keys += [("next", k) for k in obs]

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.compact:
            for prefix in ((), ("next",)) if self.next_obs else ((),):
                neighbours = tensordict.get((*prefix, keys.NEIGHBOURS))
                stored = tensordict.get((*prefix, keys.EDGE_MASK), None)
                if stored is not None and not torch.equal(stored, _edge_mask(neighbours)):
                    raise ValueError(
                        "edge_mask is not 'neighbours != own index' in the collected data, so it cannot be "
                        "rebuilt when sampling; set replay_buffer.compact=false"
                    )
        missing = [k for k in self.stored_keys if k not in tensordict.keys(True, True)]
        if missing:
            raise KeyError(f"transitions lack {missing}; the replay buffer stores {self.stored_keys}")
        return tensordict.select(*self.stored_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.compact:
            tensordict.set(keys.EDGE_MASK, _edge_mask(tensordict.get(keys.NEIGHBOURS)))
            if self.next_obs:
                tensordict.set(("next", keys.EDGE_MASK), _edge_mask(tensordict.get(("next", keys.NEIGHBOURS))))
        return tensordict

    _call = forward

    def __repr__(self) -> str:
        return f"{type(self).__name__}(compact={self.compact}, next_obs={self.next_obs}, extra_keys={self.extra_keys})"


def make_replay_buffer(
    size: int = 10_000,
    *,
    batch_size: int = 128,
    storage: str = "tensor",
    scratch_dir: str | os.PathLike | None = None,
    compact: bool = True,
    next_obs: bool = True,
    extra_keys: Sequence[str] = (),
    generator: torch.Generator | None = None,
) -> TensorDictReplayBuffer:
    """A :class:`~torchrl.data.TensorDictReplayBuffer` of transitions, uniformly sampled.

    Args:
        size: capacity in transitions (the oldest are overwritten).
        batch_size: transitions per :meth:`sample`.
        storage: ``"tensor"`` (:class:`~torchrl.data.LazyTensorStorage`, RAM) or ``"memmap"``
            (:class:`~torchrl.data.LazyMemmapStorage`, memory-mapped files in ``scratch_dir``).
        scratch_dir: folder of the memory-mapped files (None: a temporary folder).
        compact: see :class:`CompactTransitions`.
        next_obs: store next observations.
        extra_keys: further root entries to store.
        generator: a dedicated sampling generator (saved with the buffer's ``dumps``).

    Returns:
        The buffer; ``buffer.dumps(path)`` / ``buffer.loads(path)`` save and restore its
        contents, write cursor and sampling generator.
    """
    if storage == "tensor":
        store = LazyTensorStorage(int(size))
    elif storage == "memmap":
        store = LazyMemmapStorage(int(size), scratch_dir=None if scratch_dir is None else os.fspath(scratch_dir))
    else:
        raise ValueError(f"replay buffer storage must be 'tensor' or 'memmap', got {storage!r}")
    return TensorDictReplayBuffer(
        storage=store,
        batch_size=int(batch_size),
        transform=CompactTransitions(compact, next_obs=next_obs, extra_keys=extra_keys),
        generator=generator,
    )


def stored_bytes_per_transition(buffer: TensorDictReplayBuffer) -> int:
    """Bytes one stored transition takes in ``buffer`` (0 before the first write)."""
    storage = buffer.storage
    if len(storage) == 0 or getattr(storage, "_storage", None) is None:
        return 0
    total = 0
    for value in storage._storage.values(True, True):
        total += value[0].numel() * value.element_size()
    return int(total)
