"""Frontier detection on a coarsened belief, updated incrementally.

The belief is pooled in ``cell`` × ``cell`` blocks, taking the most pessimistic code of the
block (occupied before unknown before free): a pooled cell is free only when all its pixels
are known free. A frontier is a pooled free cell with between ``min_unknown`` and
``max_unknown`` unknown cells among its 8 neighbours (outside the map counts as known), as
in the reference environment (cell 4 → a 160 × 120 grid on the benchmark maps, 2–7 unknown
neighbours). Pixels beyond the map edge in a partial block count as occupied.

A pooled cell only depends on its own pixels and a frontier cell on its 3 × 3 pooled
neighbourhood, so after the belief changed inside a pixel box only the pooled cells under
the box, and the frontier cells one pooled cell around them, are recomputed.
"""

from __future__ import annotations

import numba
import numpy as np

# Pooled ranks: the block's rank is the maximum over its pixels.
POOLED_FREE, POOLED_UNKNOWN, POOLED_OCCUPIED = 0, 1, 2


@numba.njit(cache=True, nogil=True)
def update_frontiers(belief, pooled, mask, box, cell, min_unknown, max_unknown):
    """Recompute ``pooled`` and ``mask`` in place where pixels inside ``box`` changed.

    Args:
        belief: ``(H, W)`` uint8 belief.
        pooled: ``(ceil(H/cell), ceil(W/cell))`` uint8 pooled ranks (:data:`POOLED_FREE`,
            :data:`POOLED_UNKNOWN`, :data:`POOLED_OCCUPIED`).
        mask: bool frontier grid of the same shape.
        box: inclusive pixel box ``(x_min, y_min, x_max, y_max)`` of the changed pixels.
        cell: pooling block size in pixels.
        min_unknown, max_unknown: unknown-neighbour range of a frontier cell.

    Returns:
        The number of cells that were frontier cells before and are not any more (the mask
        changes nowhere else, so this is exact without a copy of the whole grid).
    """
    h, w = belief.shape
    ph, pw = pooled.shape
    r0 = max(box[1] // cell, 0)
    r1 = min(box[3] // cell, ph - 1)
    c0 = max(box[0] // cell, 0)
    c1 = min(box[2] // cell, pw - 1)
    for r in range(r0, r1 + 1):
        for c in range(c0, c1 + 1):
            y0 = r * cell
            x0 = c * cell
            if y0 + cell > h or x0 + cell > w:
                pooled[r, c] = 2
                continue
            rank = 0
            for y in range(y0, y0 + cell):
                for x in range(x0, x0 + cell):
                    v = belief[y, x]
                    if v == 2:
                        rank = 2
                        break
                    if v == 0:
                        rank = 1
                if rank == 2:
                    break
            pooled[r, c] = rank
    cleared = 0
    for r in range(max(r0 - 1, 0), min(r1 + 2, ph)):
        for c in range(max(c0 - 1, 0), min(c1 + 2, pw)):
            was = mask[r, c]
            if pooled[r, c] != 0:
                mask[r, c] = False
            else:
                count = 0
                for dr in range(-1, 2):
                    for dc in range(-1, 2):
                        rr = r + dr
                        cc = c + dc
                        if (dr != 0 or dc != 0) and 0 <= rr < ph and 0 <= cc < pw and pooled[rr, cc] == 1:
                            count += 1
                mask[r, c] = min_unknown <= count <= max_unknown
            if was and not mask[r, c]:
                cleared += 1
    return cleared


def pooled_shape(shape: tuple[int, int], cell: int) -> tuple[int, int]:
    """Shape of the pooled grid of an ``(H, W)`` belief."""
    return -(-shape[0] // cell), -(-shape[1] // cell)


class FrontierGrid:
    """The frontier cells of a belief, kept up to date as the belief changes.

    Holds the pooled ranks and the frontier grid that :func:`update_frontiers` updates in
    place, and lists the frontier pixels on demand (a scan of the whole grid, so only when
    asked and once per change).

    Args:
        belief: ``(H, W)`` uint8 belief, pooled whole on construction.
        cell, min_unknown, max_unknown: as :func:`update_frontiers`.

    Attributes:
        mask: ``(ceil(H/cell), ceil(W/cell))`` bool frontier cells.
    """

    def __init__(self, belief: np.ndarray, cell: int = 4, min_unknown: int = 2, max_unknown: int = 7):
        self.cell, self.min_unknown, self.max_unknown = int(cell), int(min_unknown), int(max_unknown)
        shape = pooled_shape(belief.shape, self.cell)
        self._pooled = np.zeros(shape, dtype=np.uint8)
        self.mask = np.zeros(shape, dtype=bool)
        self._points: np.ndarray | None = None
        h, w = belief.shape
        self.update(belief, (0, 0, w - 1, h - 1))

    def update(self, belief: np.ndarray, box: tuple[int, int, int, int]) -> int:
        """Recompute the cells under the inclusive pixel ``box`` of ``belief`` that changed;
        returns the number of frontier cells that stopped being frontier cells."""
        self._points = None
        return update_frontiers(
            belief, self._pooled, self.mask, np.array(box), self.cell, self.min_unknown, self.max_unknown
        )

    @property
    def pooled(self) -> np.ndarray:
        """``(ceil(H/cell), ceil(W/cell))`` uint8 pooled ranks (:data:`POOLED_FREE`,
        :data:`POOLED_UNKNOWN`, :data:`POOLED_OCCUPIED`); read-only view."""
        view = self._pooled.view()
        view.flags.writeable = False
        return view

    @property
    def points(self) -> np.ndarray:
        """``(F, 2)`` int32 frontier pixels (:func:`frontier_points` of :attr:`mask`)."""
        if self._points is None:
            self._points = frontier_points(self.mask, self.cell)
        return self._points


def frontier_mask(belief: np.ndarray, cell: int = 4, min_unknown: int = 2, max_unknown: int = 7) -> np.ndarray:
    """Boolean pooled grid of the belief's frontier cells, computed from scratch."""
    return FrontierGrid(belief, cell, min_unknown, max_unknown).mask


def frontier_points(mask: np.ndarray, cell: int = 4) -> np.ndarray:
    """Pixel positions ``(F, 2)`` int32 ``(x, y)`` of the frontier cells of ``mask``.

    Each pooled cell is represented by the pixel at its centre (rounded towards the far
    corner), a known-free pixel of the belief.
    """
    rows, cols = np.nonzero(mask)
    return np.stack([cols * cell + cell // 2, rows * cell + cell // 2], axis=1).astype(np.int32)
