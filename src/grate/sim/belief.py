"""Belief grid cell codes and the LiDAR sensor.

The belief is an ``(H, W)`` uint8 grid with one of three codes per pixel. Pixels only ever
go from :data:`UNKNOWN` to :data:`FREE` or :data:`OCCUPIED`, and always to the ground
truth's value, so the belief never contradicts the map.
"""

from __future__ import annotations

import math

import numba
import numpy as np

UNKNOWN = np.uint8(0)
FREE = np.uint8(1)
OCCUPIED = np.uint8(2)


def new_belief(shape: tuple[int, int]) -> np.ndarray:
    """An all-unknown belief of ``shape`` ``(H, W)``."""
    return np.zeros(shape, dtype=np.uint8)


@numba.njit(cache=True, nogil=True)
def sense(free, belief, x, y, sensor_range, n_rays):
    """Cast ``n_rays`` LiDAR rays from pixel ``(x, y)`` and reveal what they see.

    Each ray walks the grid cell by cell (exact grid traversal) from the centre of the
    robot's pixel; it reveals every cell it enters up to ``sensor_range`` pixels and stops
    after revealing the first occupied cell, so nothing behind a wall is seen.

    Args:
        free: ``(H, W)`` bool ground truth.
        belief: ``(H, W)`` uint8 belief, updated in place.
        x, y: robot pixel.
        sensor_range: range in pixels.
        n_rays: number of rays spread evenly over 360 degrees.

    Returns:
        ``(new_free, new_cells, x_min, y_min, x_max, y_max)``: the number of newly revealed
        free pixels, of all newly revealed pixels, and the inclusive bounding box of the
        revealed pixels (``x_min > x_max`` when nothing changed).
    """
    h, w = free.shape
    new_free = 0
    new_cells = 0
    x_min, y_min, x_max, y_max = w, h, -1, -1
    ox = x + 0.5
    oy = y + 0.5
    for r in range(n_rays):
        angle = 2.0 * math.pi * r / n_rays
        dx = math.cos(angle)
        dy = math.sin(angle)
        cx = x
        cy = y
        step_x = 1 if dx > 0 else -1
        step_y = 1 if dy > 0 else -1
        # Ray parameter (= distance, the direction is a unit vector) at the next x / y border.
        if abs(dx) < 1e-12:
            t_max_x = math.inf
            t_dx = math.inf
        else:
            border = cx + 1.0 if dx > 0 else float(cx)
            t_max_x = (border - ox) / dx
            t_dx = abs(1.0 / dx)
        if abs(dy) < 1e-12:
            t_max_y = math.inf
            t_dy = math.inf
        else:
            border = cy + 1.0 if dy > 0 else float(cy)
            t_max_y = (border - oy) / dy
            t_dy = abs(1.0 / dy)
        t = 0.0
        while t <= sensor_range:
            if cx < 0 or cy < 0 or cx >= w or cy >= h:
                break
            if belief[cy, cx] == 0:
                new_cells += 1
                if free[cy, cx]:
                    belief[cy, cx] = 1
                    new_free += 1
                else:
                    belief[cy, cx] = 2
                x_min = min(x_min, cx)
                x_max = max(x_max, cx)
                y_min = min(y_min, cy)
                y_max = max(y_max, cy)
            if not free[cy, cx]:
                break
            if t_max_x < t_max_y:
                t = t_max_x
                t_max_x += t_dx
                cx += step_x
            else:
                t = t_max_y
                t_max_y += t_dy
                cy += step_y
    return new_free, new_cells, x_min, y_min, x_max, y_max


@numba.njit(cache=True, nogil=True)
def first_blocking_code(belief, x0, y0, x1, y1):
    """The belief code of the first non-free cell on a segment, or ``FREE`` if it is clear.

    The segment joins the centres of pixels ``(x0, y0)`` and ``(x1, y1)``; cells are visited
    by an exact integer grid traversal. Where the segment passes exactly through a cell
    corner, both cells beside the corner must be free, so a segment never slips diagonally
    between two blocked cells. Pixels outside the grid count as occupied.

    Returns:
        ``FREE`` (1) when every crossed cell is free, else ``UNKNOWN`` (0) or ``OCCUPIED``
        (2): the code of the first blocking cell met from ``(x0, y0)``.
    """
    h, w = belief.shape
    if x0 < 0 or y0 < 0 or x0 >= w or y0 >= h or x1 < 0 or y1 < 0 or x1 >= w or y1 >= h:
        return 2
    cx = x0
    cy = y0
    if belief[cy, cx] != 1:
        return belief[cy, cx]
    step_x = 1 if x1 > x0 else -1
    step_y = 1 if y1 > y0 else -1
    adx = abs(x1 - x0)
    ady = abs(y1 - y0)
    ix = 0
    iy = 0
    while ix < adx or iy < ady:
        # Crossing times of the next vertical / horizontal border, scaled by 2*adx*ady so
        # that they are exact integers.
        tx = (2 * ix + 1) * ady if ix < adx else 1 << 62
        ty = (2 * iy + 1) * adx if iy < ady else 1 << 62
        if tx < ty:
            cx += step_x
            ix += 1
        elif ty < tx:
            cy += step_y
            iy += 1
        else:
            side = belief[cy, cx + step_x]
            if side != 1:
                return side
            side = belief[cy + step_y, cx]
            if side != 1:
                return side
            cx += step_x
            cy += step_y
            ix += 1
            iy += 1
        if belief[cy, cx] != 1:
            return belief[cy, cx]
    return 1
