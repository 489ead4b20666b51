"""A convolutional network that completes the belief: which unknown pixels are free.

The network reads the belief at a coarse block resolution and predicts, for every block,
the fraction of its pixels that are free in the ground truth. Its training labels are free:
every simulated state labels every unknown block with the map it came from (see
:mod:`grate.training.map_completion`). A planner that plans on its completion reads only the
belief, so it is not privileged (:mod:`grate.planners.lookahead`).

**Input** (:func:`belief_blocks`): the belief (0 unknown, 1 free, 2 occupied) cut into
``block × block`` pixel blocks, four channels per block: the fractions of known-free and
known-occupied pixels, the unknown fraction, and 1 inside the map (0 in the padding that
rounds the grid up to the network's stride, and beyond the map in the zero padding of its
convolutions, so the map border reads as its own thing, not as unknown space).

**Network** (:class:`MapCompletionNet`): a small U-Net. A stride-2 stem halves the block
grid, three stride-2 stages halve it again (receptive field a few hundred pixels at
``block = 4``), and a decoder with skip connections brings it back to the block grid,
where the last layer also sees the input. One logit per block.

Shapes:
    input ``(N, 4, H_b, W_b)`` with ``H_b, W_b`` multiples of :data:`STRIDE`
    → logits ``(N, 1, H_b, W_b)``.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from grate.modules.policy_io import CheckpointError, atomic_save, check_state_dict, read_grate_file

__all__ = [
    "COMPLETION_FORMAT",
    "INPUT_CHANNELS",
    "STRIDE",
    "MapCompletionConfig",
    "MapCompletionNet",
    "belief_blocks",
    "load_map_completion",
    "save_map_completion",
]

#: ``format`` of a map-completion file (:func:`save_map_completion`).
COMPLETION_FORMAT = "grate-map-completion-v1"

#: Channels per block of :func:`belief_blocks`.
INPUT_CHANNELS = 4
#: The block grid is padded to a multiple of this (the stem and three stages halve it).
STRIDE = 16


def belief_blocks(belief: np.ndarray, block: int) -> np.ndarray:
    """The network's input for one belief.

    Args:
        belief: ``(H, W)`` uint8, 0 unknown / 1 free / 2 occupied.
        block: pixels per block side.

    Returns:
        ``(4, H_b, W_b)`` float32, ``H_b = ceil(ceil(H / block) / STRIDE) · STRIDE`` (same for
        ``W_b``): known-free, known-occupied and unknown fractions and an inside-map flag.
    """
    h, w = belief.shape
    hb, wb = -(-h // block), -(-w // block)
    hp, wp = -(-hb // STRIDE) * STRIDE, -(-wb // STRIDE) * STRIDE
    padded = np.zeros((hp * block, wp * block), np.uint8)
    inside = np.zeros_like(padded, dtype=bool)
    padded[:h, :w] = belief
    inside[:h, :w] = True

    def fraction(mask: np.ndarray) -> np.ndarray:
        return mask.reshape(hp, block, wp, block).mean((1, 3), dtype=np.float32)

    free, occupied, area = fraction(padded == 1), fraction(padded == 2), fraction(inside)
    return np.stack([free, occupied, area - free - occupied, area]).astype(np.float32)


@dataclass
class MapCompletionConfig:
    """Sizes of :class:`MapCompletionNet`.

    Args:
        block: pixels per block side of the input and output grid.
        width: channels of the stem; the stages have 2, 3 and 4 times as many.
    """

    block: int = 4
    width: int = 24

    def to_dict(self) -> dict:
        return asdict(self)


def _conv(c_in: int, c_out: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=dilation, dilation=dilation),
        nn.GroupNorm(4, c_out),
        nn.SiLU(),
    )


class MapCompletionNet(nn.Module):
    """Per-block logits that the ground truth is free there (see :mod:`grate.modules.map_completion`).

    Args:
        config: sizes.

    Shapes:
        ``(N, 4, H_b, W_b)`` → ``(N, 1, H_b, W_b)``; ``H_b, W_b`` multiples of :data:`STRIDE`.

    Examples:
        >>> net = MapCompletionNet(MapCompletionConfig(width=8))
        >>> belief = np.zeros((60, 70), np.uint8)
        >>> x = torch.from_numpy(belief_blocks(belief, 4))[None]
        >>> tuple(net(x).shape)
        (1, 1, 16, 32)
    """

    def __init__(self, config: MapCompletionConfig = MapCompletionConfig()):
        super().__init__()
        self.config = config
        w = config.width
        self.stem = nn.Sequential(_conv(INPUT_CHANNELS, w, stride=2), _conv(w, w))
        self.down1 = nn.Sequential(_conv(w, 2 * w, stride=2), _conv(2 * w, 2 * w))
        self.down2 = nn.Sequential(_conv(2 * w, 3 * w, stride=2), _conv(3 * w, 3 * w))
        self.down3 = nn.Sequential(_conv(3 * w, 4 * w, stride=2), _conv(4 * w, 4 * w, dilation=2))
        self.up2 = _conv(4 * w + 3 * w, 3 * w)
        self.up1 = _conv(3 * w + 2 * w, 2 * w)
        self.up0 = _conv(2 * w + w, w)
        self.head = nn.Sequential(_conv(w + INPUT_CHANNELS, w), nn.Conv2d(w, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s0 = self.stem(x)  # (N, w, H/2, W/2)
        s1 = self.down1(s0)  # (N, 2w, H/4, W/4)
        s2 = self.down2(s1)  # (N, 3w, H/8, W/8)
        s3 = self.down3(s2)  # (N, 4w, H/16, W/16)
        y = self.up2(torch.cat([F.interpolate(s3, scale_factor=2.0), s2], 1))
        y = self.up1(torch.cat([F.interpolate(y, scale_factor=2.0), s1], 1))
        y = self.up0(torch.cat([F.interpolate(y, scale_factor=2.0), s0], 1))
        return self.head(torch.cat([F.interpolate(y, scale_factor=2.0), x], 1))

    @torch.no_grad()
    def free_probability(self, belief: np.ndarray) -> np.ndarray:
        """Free probability per block of one belief.

        Args:
            belief: ``(H, W)`` uint8, 0 unknown / 1 free / 2 occupied.

        Returns:
            ``(ceil(H / block), ceil(W / block))`` float32.
        """
        block = self.config.block
        h, w = belief.shape
        logits = self(torch.from_numpy(belief_blocks(belief, block))[None])[0, 0]
        return torch.sigmoid(logits[: -(-h // block), : -(-w // block)]).numpy()

    def __repr__(self) -> str:
        params = sum(p.numel() for p in self.parameters())
        return f"{type(self).__name__}(block={self.config.block}, width={self.config.width}, params={params})"


def save_map_completion(net: MapCompletionNet, path: str | os.PathLike, metadata: dict[str, Any] | None = None) -> Path:
    """Write ``net`` (config, weights, ``metadata``) to ``path`` atomically."""
    payload = {
        "format": COMPLETION_FORMAT,
        "config": net.config.to_dict(),
        "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()},
        "metadata": dict(metadata or {}),
    }
    return atomic_save(payload, path)


def load_map_completion(path: str | os.PathLike) -> tuple[MapCompletionNet, dict[str, Any]]:
    """The network in a file of :func:`save_map_completion` (in eval mode) and its metadata.

    Raises:
        CheckpointError: the file is missing or unreadable, is another kind of grate file,
            or its weights do not fit its config.
    """
    payload = read_grate_file(path, "map-completion file")
    if payload.get("format") != COMPLETION_FORMAT:
        raise CheckpointError(f"{path} is not a map-completion file (format {payload.get('format')!r}, "
                              f"expected {COMPLETION_FORMAT!r})")
    known = {f.name for f in fields(MapCompletionConfig)}
    config = dict(payload.get("config") or {})
    if set(config) - known:
        raise CheckpointError(f"map-completion file {path}: unknown config keys {sorted(set(config) - known)}")
    net = MapCompletionNet(MapCompletionConfig(**config))
    check_state_dict(payload["state_dict"], net, source=f"map-completion file {path}")
    net.load_state_dict(payload["state_dict"])
    return net.eval(), dict(payload.get("metadata") or {})
