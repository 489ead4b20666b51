"""Metric occupancy grids in the ROS ``nav_msgs/OccupancyGrid`` convention, and conservative
resampling between resolutions.

An :class:`OccupancyGrid` is what a ROS ``map_server`` publishes and what SLAM
(gmapping, cartographer, slam_toolbox) produces: an ``(H, W)`` int8 array, ``-1`` unknown and
``0``–``100`` occupancy, stored row-major with **row 0 at the origin** (the lowest ``y``), a
resolution in metres per cell and the origin, the map-frame position in metres of the
lower-left corner of cell ``(0, 0)``. Cell ``(row, col)`` covers
``x ∈ [ox + col·res, ox + (col+1)·res)``, ``y ∈ [oy + row·res, oy + (row+1)·res)``.

The simulator and the planners work on *ranks* (:data:`RANK_FREE` < :data:`RANK_UNKNOWN` <
:data:`RANK_OCCUPIED`) at their own scale (:data:`PLANNER_RESOLUTION`, 0.1 m per cell, the
scale the policies were trained at). :func:`resample_ranks` moves a grid to another resolution
and origin pessimistically: a target cell takes the highest rank of the source cells it
overlaps, so it is free only if all of it is known free, and occupied as soon as any part of
it is occupied.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

__all__ = [
    "FREE_VALUE",
    "OCCUPIED_VALUE",
    "PLANNER_RESOLUTION",
    "RANK_FREE",
    "RANK_OCCUPIED",
    "RANK_UNKNOWN",
    "UNKNOWN_VALUE",
    "OccupancyGrid",
    "occupancy_ranks",
    "resample_ranks",
]

FREE_VALUE = 0
OCCUPIED_VALUE = 100
UNKNOWN_VALUE = -1

RANK_FREE, RANK_UNKNOWN, RANK_OCCUPIED = 0, 1, 2

PLANNER_RESOLUTION = 0.1
"""Metres per cell of the simulator and planners: the policies were trained on 640 × 480 px
dungeon maps read at 0.1 m/px (8 m sensor range = 80 px, 1.8 m node spacing = 18 px)."""

# Cell edges within this fraction of a cell of each other are the same edge (float noise).
_EDGE_TOLERANCE = 1e-6


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """A metric occupancy grid in the ROS ``OccupancyGrid`` convention.

    Args:
        data: ``(H, W)`` int8, ``-1`` unknown, ``0`` (free) .. ``100`` (occupied); row 0 is
            the row at the origin (lowest ``y``), as in ``OccupancyGrid.data`` reshaped to
            ``(height, width)``.
        resolution: metres per cell (> 0).
        origin: ``(x, y)`` in metres of the lower-left corner of cell ``(0, 0)`` in the map
            frame.
        name: a label (the map file's stem for loaded maps).
    """

    data: np.ndarray
    resolution: float
    origin: tuple[float, float]
    name: str = "grid"

    @property
    def height(self) -> int:
        return int(self.data.shape[0])

    @property
    def width(self) -> int:
        return int(self.data.shape[1])

    @property
    def size_m(self) -> tuple[float, float]:
        """``(width, height)`` of the grid in metres."""
        return self.width * self.resolution, self.height * self.resolution

    def cell(self, x: float, y: float) -> tuple[int, int]:
        """``(row, col)`` of the cell holding map-frame point ``(x, y)`` (may lie outside)."""
        col = math.floor((x - self.origin[0]) / self.resolution + _EDGE_TOLERANCE)
        row = math.floor((y - self.origin[1]) / self.resolution + _EDGE_TOLERANCE)
        return row, col

    def image(self) -> np.ndarray:
        """``data`` flipped to image orientation (row 0 at the top, the largest ``y``)."""
        return self.data[::-1]

    def __repr__(self) -> str:
        return (
            f"OccupancyGrid(name={self.name!r}, size={self.width}x{self.height}, "
            f"resolution={self.resolution}, origin={self.origin})"
        )


def occupancy_ranks(data: np.ndarray, free_max: int = 25, occupied_min: int = 65) -> np.ndarray:
    """Ranks of ``OccupancyGrid`` values: ``0 ≤ v ≤ free_max`` free, ``v ≥ occupied_min``
    occupied, anything else (``-1``, values between the thresholds) unknown.

    The defaults are the thresholds ``map_saver`` writes maps with (0.25 and 0.65).

    **Shapes:** ``(H, W)`` int8 → ``(H, W)`` uint8.
    """
    lut = np.full(256, RANK_UNKNOWN, dtype=np.uint8)
    values = np.arange(256, dtype=np.int64)
    signed = np.where(values > 127, values - 256, values)  # the int8 reading of each byte
    lut[(signed >= 0) & (signed <= free_max)] = RANK_FREE
    lut[signed >= occupied_min] = RANK_OCCUPIED
    return lut[np.ascontiguousarray(data).view(np.uint8)]


@numba.njit(cache=True, nogil=True)
def _block_max(ranks, r_lo, r_hi, c_lo, c_hi, out):
    """``out[i, j] = max(ranks[r_lo[i]:r_hi[i], c_lo[j]:c_hi[j]])`` (0 for an empty block)."""
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            best = 0
            for r in range(r_lo[i], r_hi[i]):
                for c in range(c_lo[j], c_hi[j]):
                    v = ranks[r, c]
                    if v > best:
                        best = v
                if best == RANK_OCCUPIED:
                    break
            out[i, j] = best


def _cover(target_origin: float, target_res: float, count: int, source_origin: float, source_res: float):
    """Source index ranges ``[lo, hi)`` covered by each of ``count`` target cells along one axis
    (unclipped: they may leave the source)."""
    edges = (target_origin + np.arange(count + 1) * target_res - source_origin) / source_res
    lo = np.floor(edges[:-1] + _EDGE_TOLERANCE).astype(np.int64)
    hi = np.ceil(edges[1:] - _EDGE_TOLERANCE).astype(np.int64)
    return lo, np.maximum(hi, lo + 1)


def resample_ranks(
    ranks: np.ndarray,
    source_resolution: float,
    source_origin: tuple[float, float],
    target_resolution: float,
    target_origin: tuple[float, float],
    target_shape: tuple[int, int],
    outside: int = RANK_UNKNOWN,
) -> np.ndarray:
    """Resample a rank grid conservatively: each target cell takes the highest rank of the
    source cells it overlaps (and ``outside`` for any part of it beyond the source).

    Both grids are in the ``OccupancyGrid`` orientation (row 0 at the origin). A compiled
    kernel visits each target cell's source block once: cost linear in the source cells
    covered, for any ratio of resolutions.

    Args:
        ranks: ``(H, W)`` uint8 source ranks.
        source_resolution, source_origin: the source's metres per cell and origin.
        target_resolution, target_origin: the target's.
        target_shape: ``(H', W')`` of the target.
        outside: the rank of space beyond the source: occupied for a ground truth whose
            outside is a wall, unknown for a live map, or free to let cells at the source's edge
            take what the source says about their covered part only. A target cell wholly
            beyond the source is at least unknown.

    Returns:
        ``(H', W')`` uint8 ranks.
    """
    h, w = ranks.shape
    th, tw = int(target_shape[0]), int(target_shape[1])
    r_lo, r_hi = _cover(target_origin[1], target_resolution, th, source_origin[1], source_resolution)
    c_lo, c_hi = _cover(target_origin[0], target_resolution, tw, source_origin[0], source_resolution)
    r_out = (r_lo < 0) | (r_hi > h)
    c_out = (c_lo < 0) | (c_hi > w)
    r_lo, r_hi = np.clip(r_lo, 0, h), np.clip(r_hi, 0, h)
    c_lo, c_hi = np.clip(c_lo, 0, w), np.clip(c_hi, 0, w)
    result = np.zeros((th, tw), dtype=np.uint8)
    _block_max(np.ascontiguousarray(ranks, dtype=np.uint8), r_lo, r_hi, c_lo, c_hi, result)
    empty = (r_lo >= r_hi)[:, None] | (c_lo >= c_hi)[None, :]
    partial = r_out[:, None] | c_out[None, :]
    result[partial] = np.maximum(result[partial], outside)
    result[empty] = max(outside, RANK_UNKNOWN)
    return result
