"""Training the map-completion network: simulated states, labelled by their own ground truth.

**States** (:func:`collect_completion_states`): the utility planner explores each map (the
``coverage`` done rule, so that episodes run into the last corners); a random ``keep``
fraction of the states it passes through is stored at the network's block resolution (the
known-free and known-occupied pixel counts of every block, uint8), with the map's free-pixel
counts as the label. Nothing is simulated twice and no rollout runs: a state costs a
planner decision.

**Loss** (:func:`train_map_completion`): binary cross-entropy of the predicted free fraction
of every block against the true one, on the blocks that are mostly unknown and lie within
``reach`` px of the known region (farther, the planner never asks), in random square crops
centred near the known region's edge; a crop's ``margin`` blocks at each side carry no loss
(their context is cut off). Crops are rotated and mirrored at random: maps have no
preferred direction. AdamW with a one-cycle learning rate.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np
import torch
from scipy.ndimage import distance_transform_edt
from torch.nn import functional as F

from grate.maps.grid_map import GridMap
from grate.modules.map_completion import MapCompletionConfig, MapCompletionNet, belief_blocks
from grate.modules.policy_io import atomic_save, read_grate_file
from grate.planners.classical import DEFAULT_UTILITY_DECAY
from grate.planners.episode import slot_scores, utility_slot_costs
from grate.sim.exploration import Exploration, SimConfig

__all__ = [
    "CompletionStates",
    "CompletionTrainingConfig",
    "collect_completion_states",
    "completion_loss",
    "train_map_completion",
]

logger = logging.getLogger(__name__)

# Counts of ``block × block`` pixels are stored as uint8.
_MAX_BLOCK = 15


@dataclass
class CompletionStates:
    """Belief states at block resolution and the ground truth of their maps.

    Attributes:
        block: pixels per block side.
        known: ``(N, 2, H_b, W_b)`` uint8 per state: known-free and known-occupied pixel
            counts of every block (grids of one map size; see :func:`belief_blocks`).
        inside: ``(M, H_b, W_b)`` uint8 per map: pixels of the block inside the map.
        truth: ``(M, H_b, W_b)`` uint8 per map: ground-truth free pixels of the block.
        map_index: ``(N,)`` int64, the map of each state.
    """

    block: int
    known: np.ndarray
    inside: np.ndarray
    truth: np.ndarray
    map_index: np.ndarray

    def __len__(self) -> int:
        return len(self.map_index)

    def features(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """State ``i`` as the network's input ``(4, H_b, W_b)`` and its label ``(H_b, W_b)``
        (free fraction per block), both float32."""
        area = float(self.block * self.block)
        free, occupied = self.known[i, 0] / area, self.known[i, 1] / area
        inside = self.inside[self.map_index[i]] / area
        x = np.stack([free, occupied, inside - free - occupied, inside]).astype(np.float32)
        return x, (self.truth[self.map_index[i]] / area).astype(np.float32)


def _block_counts(grid: np.ndarray, block: int, channels: slice | int) -> np.ndarray:
    """uint8 pixel counts per block of :func:`belief_blocks` ``channels`` of ``grid`` (read as
    a belief), on its grid: ``(2, H_b, W_b)`` for ``slice(0, 2)`` (known free, known occupied)."""
    return np.rint(belief_blocks(grid.astype(np.uint8), block)[channels] * block * block).astype(np.uint8)


def _episode_states(args: tuple[GridMap, SimConfig, int, float, int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    grid_map, sim, block, keep, seed, max_steps = args
    rng = np.random.default_rng(seed)
    episode = Exploration(grid_map, sim)
    known = []
    while not episode.complete and episode.steps < max_steps:
        if rng.random() < keep:
            known.append(_block_counts(episode.belief, block, slice(0, 2)))
        episode.step(slot_scores(episode.valid_slots(), utility_slot_costs(episode, DEFAULT_UTILITY_DECAY)).slot)
    truth, inside = _block_counts(grid_map.free, block, 0), _block_counts(grid_map.free, block, 3)
    return np.stack(known) if known else np.zeros((0, 2) + inside.shape, np.uint8), inside, truth


def collect_completion_states(
    maps: Sequence[GridMap],
    block: int = 4,
    keep: float = 0.5,
    seed: int = 0,
    workers: int = 1,
    sim: SimConfig = SimConfig(done_rule="coverage"),
    max_steps: int = 128,
) -> CompletionStates:
    """States of the utility planner's episodes on ``maps`` (see the module docstring).

    Args:
        maps: maps of one size.
        block: pixels per block side (at most 15).
        keep: fraction of each episode's states stored, in (0, 1].
        seed: seed of the choice of states (map ``i`` uses ``seed + i``).
        workers: processes.
        sim: the simulation settings of the episodes.
        max_steps: most moves of one episode.

    Raises:
        ValueError: maps of several sizes, or a setting out of range.
    """
    if not 1 <= block <= _MAX_BLOCK:
        raise ValueError(f"block must be 1..{_MAX_BLOCK} px, got {block!r}")
    if not 0 < keep <= 1:
        raise ValueError(f"keep must be a fraction in (0, 1], got {keep!r}")
    shapes = {m.free.shape for m in maps}
    if len(shapes) != 1:
        raise ValueError(f"collect_completion_states needs maps of one size, got sizes {sorted(shapes)}")
    jobs = [(m, sim, block, keep, seed + i, max_steps) for i, m in enumerate(maps)]
    if workers > 1:
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            results = pool.map(_episode_states, jobs, chunksize=max(1, len(jobs) // (8 * workers)))
    else:
        results = [_episode_states(job) for job in jobs]
    return CompletionStates(
        block=block,
        known=np.concatenate([r[0] for r in results]),
        inside=np.stack([r[1] for r in results]),
        truth=np.stack([r[2] for r in results]),
        map_index=np.concatenate([np.full(len(r[0]), i, np.int64) for i, r in enumerate(results)]),
    )


@dataclass
class CompletionTrainingConfig:
    """Settings of :func:`train_map_completion`.

    Args:
        steps: optimiser steps.
        batch_size: crops per step.
        crop: blocks per side of a crop.
        margin: blocks at each side of a crop without loss.
        reach: px beyond the known region where the loss counts.
        lr: peak learning rate (one-cycle).
        weight_decay: AdamW's.
        seed: of the crops.
    """

    steps: int = 4000
    batch_size: int = 16
    crop: int = 64
    margin: int = 8
    reach: float = 100.0
    lr: float = 2e-3
    weight_decay: float = 1e-4
    seed: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


def _loss_weight(x: np.ndarray, reach_blocks: float) -> tuple[np.ndarray, np.ndarray]:
    """The blocks the loss counts, ``(H_b, W_b)`` bool (mostly unknown, within reach of the
    known region), and every block's distance in blocks to the nearest known block."""
    unknown = x[2] > 0.5
    distance = distance_transform_edt(unknown)
    return unknown & (distance <= reach_blocks), distance


@torch.no_grad()
def completion_loss(net: MapCompletionNet, states: CompletionStates, reach: float = CompletionTrainingConfig.reach) -> float:
    """The fit's cross-entropy on whole states (no crops): over every block the loss counts
    within ``reach`` px, a held-out figure for states the network was not fitted to."""
    total, count = 0.0, 0.0
    for i in range(len(states)):
        x, y = states.features(i)
        weight, _ = _loss_weight(x, reach / states.block)
        logits = net(torch.from_numpy(x)[None])[0, 0]
        per_block = F.binary_cross_entropy_with_logits(logits, torch.from_numpy(y), reduction="none")
        total += float(per_block[torch.from_numpy(weight)].sum())
        count += float(weight.sum())
    return total / max(count, 1.0)


class _Crops:
    """Random training crops of :class:`CompletionStates` (see the module docstring)."""

    def __init__(self, states: CompletionStates, config: CompletionTrainingConfig):
        self.states, self.config = states, config
        self.rng = np.random.default_rng(config.seed)
        self.reach_blocks = config.reach / states.block

    def sample(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(B, 4, C, C)`` inputs, ``(B, 1, C, C)`` labels and loss weights."""
        c, m = self.config.crop, self.config.margin
        xs, ys, ws = [], [], []
        while len(xs) < self.config.batch_size:
            x, y = self.states.features(int(self.rng.integers(len(self.states))))
            weight, distance = _loss_weight(x, self.reach_blocks)
            edge = np.argwhere(weight & (distance <= 3))
            if len(edge) == 0:
                continue
            x, y, weight = (np.pad(a, [(0, 0)] * (a.ndim - 2) + [(0, max(0, c - a.shape[-2])), (0, max(0, c - a.shape[-1]))])
                            for a in (x, y, weight))
            h, w = y.shape
            r, col = edge[self.rng.integers(len(edge))] + self.rng.integers(-m, m + 1, size=2)
            r0, c0 = int(np.clip(r - c // 2, 0, h - c)), int(np.clip(col - c // 2, 0, w - c))
            window = np.s_[..., r0:r0 + c, c0:c0 + c]
            x, y, weight = x[window], y[window], weight[window].astype(np.float32)
            weight[:m], weight[-m:], weight[:, :m], weight[:, -m:] = 0, 0, 0, 0
            turns, mirror = int(self.rng.integers(4)), bool(self.rng.random() < 0.5)
            x, y, weight = (np.rot90(a, turns, axes=(-2, -1)) for a in (x, y, weight))
            if mirror:
                x, y, weight = (a[..., ::-1] for a in (x, y, weight))
            xs.append(x.copy())
            ys.append(y.copy())
            ws.append(weight.copy())
        return (torch.from_numpy(np.stack(xs)), torch.from_numpy(np.stack(ys))[:, None],
                torch.from_numpy(np.stack(ws))[:, None])


def train_map_completion(
    states: CompletionStates,
    config: CompletionTrainingConfig = CompletionTrainingConfig(),
    net: Optional[MapCompletionNet] = None,
    callback: Optional[Callable[[int, float], None]] = None,
    checkpoint: str | os.PathLike | None = None,
    checkpoint_every: int = 500,
    log_every: int = 100,
) -> MapCompletionNet:
    """Fit a map-completion network to ``states`` (see the module docstring).

    Args:
        states: the training states.
        config: the settings.
        net: the network to fit (None: a new one with the states' block size).
        callback: called as ``callback(step, mean loss since the last call)`` every
            ``log_every`` steps and at the last.
        checkpoint: a training-state file (network, optimiser, schedule, crop generator,
            step), written atomically every ``checkpoint_every`` steps; where it exists the
            fit continues from it, as if never interrupted.
        checkpoint_every: steps between two training-state files.
        log_every: steps between two logged losses.

    Returns:
        The network, in eval mode.

    Raises:
        ValueError: ``net`` works at another block size than the states, the crop is too
            small for the network, or the training-state file holds another fit.
    """
    if net is None:
        net = MapCompletionNet(MapCompletionConfig(block=states.block))
    if net.config.block != states.block:
        raise ValueError(f"the network reads {net.config.block}-px blocks, the states have {states.block}-px blocks")
    if config.crop % 16 or config.crop <= 2 * config.margin:
        raise ValueError(f"crop must be a multiple of 16 blocks larger than twice the margin, got crop={config.crop}, "
                         f"margin={config.margin}")
    torch.manual_seed(config.seed)
    crops = _Crops(states, config)
    optimiser = torch.optim.AdamW(net.parameters(), config.lr, weight_decay=config.weight_decay)
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimiser, config.lr, total_steps=config.steps, pct_start=0.05)
    first = 1
    if checkpoint is not None and Path(checkpoint).is_file():
        first = _restore(checkpoint, config, net, optimiser, schedule, crops, states) + 1
        logger.info("completion: continuing from %s at step %d", checkpoint, first)
    net.train()
    losses, started = [], time.perf_counter()
    for step in range(first, config.steps + 1):
        x, y, weight = crops.sample()
        per_block = F.binary_cross_entropy_with_logits(net(x), y, reduction="none")
        loss = (per_block * weight).sum() / weight.sum().clamp(min=1.0)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"map-completion training diverged at step {step} (loss {float(loss)})")
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
        losses.append(loss.item())
        if checkpoint is not None and (step % checkpoint_every == 0 or step == config.steps):
            atomic_save({"format": _STATE_FORMAT, "step": step, "training": config.to_dict(),
                         "network": net.config.to_dict(), "states": len(states), "state_dict": net.state_dict(),
                         "optimiser": optimiser.state_dict(), "schedule": schedule.state_dict(),
                         "crops": crops.rng.bit_generator.state}, checkpoint)
        if step % log_every == 0 or step == config.steps:
            mean = float(np.mean(losses))
            logger.info("completion/step=%d completion/loss=%.4f wall=%.0fs", step, mean, time.perf_counter() - started)
            if callback is not None:
                callback(step, mean)
            losses = []
    return net.eval()


_STATE_FORMAT = "grate-map-completion-training-v1"


def _restore(path: str | os.PathLike, config: CompletionTrainingConfig, net: MapCompletionNet,
             optimiser: torch.optim.Optimizer, schedule: torch.optim.lr_scheduler.LRScheduler, crops: _Crops,
             states: CompletionStates) -> int:
    """Load a training state of :func:`train_map_completion` into the fit; returns its step."""
    payload = read_grate_file(path, "map-completion training state")
    if payload.get("format") != _STATE_FORMAT:
        raise ValueError(f"{path} is not a map-completion training state (format {payload.get('format')!r})")
    differ = [f"{name} (saved {payload[name]!r}, now {now!r})"
              for name, now in (("training", config.to_dict()), ("network", net.config.to_dict()), ("states", len(states)))
              if payload.get(name) != now]
    if differ:
        raise ValueError(f"the training state {path} is of another fit: " + "; ".join(differ)
                         + ". Use the settings that wrote it, or delete it to start afresh.")
    net.load_state_dict(payload["state_dict"])
    optimiser.load_state_dict(payload["optimiser"])
    schedule.load_state_dict(payload["schedule"])
    crops.rng.bit_generator.state = payload["crops"]
    return int(payload["step"])
