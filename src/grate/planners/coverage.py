"""Greedy weighted set cover: the viewpoints that together see what is left to see.

Elements (frontier cells, groups of unseen pixels) carry weights; each candidate viewpoint
sees a set of them. The greedy cover repeatedly takes the viewpoint that sees the largest
weight not yet covered — within a factor ``ln(E) + 1`` of the smallest cover, and the
usual choice of viewpoint planners (TARE samples viewpoints the same way).
"""

from __future__ import annotations

import numpy as np

__all__ = ["greedy_set_cover"]


def greedy_set_cover(
    sees: np.ndarray, weight: np.ndarray, *, leave: float = 0.0, min_gain: float = 1e-9
) -> np.ndarray:
    """Viewpoints, in the order picked, until at most ``leave`` weight is uncovered.

    Args:
        sees: ``(E, S)`` bool, ``sees[e, s]``: viewpoint ``s`` sees element ``e``.
        weight: ``(E,)`` non-negative element weights (0: already seen).
        leave: stop once the uncovered weight is at most this.
        min_gain: stop when no viewpoint adds at least this much weight.

    Returns:
        ``(C,)`` int64 viewpoint indices; ties go to the lowest index.

    Examples:
        >>> sees = np.array([[1, 0, 1], [1, 0, 0], [0, 1, 1]], dtype=bool)
        >>> greedy_set_cover(sees, np.array([1.0, 1.0, 1.0])).tolist()
        [0, 1]
    """
    live = weight > 0
    sees = sees[live]
    remaining_weight = weight[live].astype(np.float64)
    gain = remaining_weight @ sees  # (S,)
    remaining = remaining_weight.sum()
    chosen: list[int] = []
    while remaining > leave:
        best = int(np.argmax(gain))
        if gain[best] < min_gain:
            break
        chosen.append(best)
        hit = sees[:, best] & (remaining_weight > 0)
        gain -= remaining_weight[hit] @ sees[hit]
        remaining -= remaining_weight[hit].sum()
        remaining_weight[hit] = 0.0
    return np.array(chosen, dtype=np.int64)
