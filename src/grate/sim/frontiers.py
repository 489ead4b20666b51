"""Frontier detection on a coarsened belief.

The belief is pooled in ``cell`` × ``cell`` blocks, taking the most pessimistic code of the
block (occupied before unknown before free): a pooled cell is free only when all its pixels
are known free. A frontier is a pooled free cell with between ``min_unknown`` and
``max_unknown`` unknown cells among its 8 neighbours (outside the map counts as known), as
in the reference environment (cell 4 → a 160 × 120 grid on the benchmark maps, 2–7 unknown
neighbours). Pixels beyond the map edge in a partial block count as occupied.
"""

from __future__ import annotations

import numba
import numpy as np

# Pooled ranks: the block's rank is the maximum over its pixels.
POOLED_FREE, POOLED_UNKNOWN, POOLED_OCCUPIED = 0, 1, 2


@numba.njit(cache=True, nogil=True)
def pool_belief(belief, cell):
    """Pool the ``(H, W)`` belief into a ``(ceil(H/cell), ceil(W/cell))`` uint8 grid of ranks
    (:data:`POOLED_FREE`, :data:`POOLED_UNKNOWN`, :data:`POOLED_OCCUPIED`)."""
    h, w = belief.shape
    ph = (h + cell - 1) // cell
    pw = (w + cell - 1) // cell
    pooled = np.zeros((ph, pw), dtype=np.uint8)
    for r in range(ph):
        for c in range(pw):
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
    return pooled


@numba.njit(cache=True, nogil=True)
def frontier_mask(belief, cell=4, min_unknown=2, max_unknown=7):
    """Boolean ``(ceil(H/cell), ceil(W/cell))`` grid of the belief's frontier cells."""
    pooled = pool_belief(belief, cell)
    ph, pw = pooled.shape
    mask = np.zeros((ph, pw), dtype=np.bool_)
    for r in range(ph):
        for c in range(pw):
            if pooled[r, c] != 0:
                continue
            count = 0
            for dr in range(-1, 2):
                for dc in range(-1, 2):
                    rr = r + dr
                    cc = c + dc
                    if (dr != 0 or dc != 0) and 0 <= rr < ph and 0 <= cc < pw and pooled[rr, cc] == 1:
                        count += 1
            mask[r, c] = min_unknown <= count <= max_unknown
    return mask


def frontier_points(mask: np.ndarray, cell: int = 4) -> np.ndarray:
    """Pixel positions ``(F, 2)`` int32 ``(x, y)`` of the frontier cells of ``mask``.

    Each pooled cell is represented by the pixel at its centre (rounded towards the far
    corner), a known-free pixel of the belief.
    """
    rows, cols = np.nonzero(mask)
    return np.stack([cols * cell + cell // 2, rows * cell + cell // 2], axis=1).astype(np.int32)
