"""Open routes: the order in which to visit a few points from a fixed start.

An *open* route starts at point 0 and visits every other point once, ending anywhere; its
length is the sum of ``dist`` over consecutive points. The viewpoint planners
(:mod:`grate.planners.tare`, :mod:`grate.planners.oracle`) order 1–40 viewpoints this way on
graph path lengths.

:func:`solve_open_route` is exact (Held-Karp dynamic programming) up to
:data:`EXACT_ROUTE_POINTS` points and otherwise builds a nearest-neighbour route and
improves it with 2-opt until no segment reversal shortens it. The 2-opt step evaluates all
``O(m²)`` reversals of the route at once as one array expression; an open route is a closed
one through a dummy end point at distance 0 from everything, so the same expression covers
the free end. On random instances of 5–40 points (``benchmarks/route_solvers.py``) it takes
0.3–1.2 ms against 22–28 ms for OR-Tools' routing solver (guided local search, 20 ms
limit), with routes within 1.1 % of OR-Tools' on 5–20 points and 9 % shorter on 40, which
is why the planners use it and OR-Tools is not a dependency.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "EXACT_ROUTE_POINTS",
    "exact_open_route",
    "nearest_neighbour_route",
    "route_length",
    "solve_open_route",
    "two_opt",
]

EXACT_ROUTE_POINTS = 8
"""Routes of up to this many points (start included) are solved exactly: the dynamic
programme costs ``2^(m-1) · (m-1)²`` operations (about 1 ms at 8 points, 4 ms at 10)."""


def route_length(dist: np.ndarray, order: np.ndarray) -> float:
    """Length of the open route ``order`` (point indices, starting with 0) under ``dist``
    ``(m, m)``."""
    order = np.asarray(order)
    return float(dist[order[:-1], order[1:]].sum())


def nearest_neighbour_route(dist: np.ndarray) -> np.ndarray:
    """``(m,)`` route from point 0 that always moves to the closest unvisited point."""
    m = dist.shape[0]
    order = np.zeros(m, dtype=np.int64)
    unvisited = np.ones(m, dtype=bool)
    unvisited[0] = False
    for step in range(1, m):
        row = np.where(unvisited, dist[order[step - 1]], np.inf)
        order[step] = int(np.argmin(row))
        unvisited[order[step]] = False
    return order


def two_opt(dist: np.ndarray, order: np.ndarray, tolerance: float = 1e-9) -> np.ndarray:
    """Improve the open route ``order`` by segment reversals until none shortens it.

    Each round scores every reversal of ``order[i..j]`` (``1 <= i < j <= m-1``) at once and
    applies the best one (best-improvement 2-opt); ``dist`` must be symmetric.

    **Shapes:** ``dist (m, m)``, ``order (m,)`` with ``order[0] == 0`` → ``(m,)``.
    """
    order = np.array(order, dtype=np.int64)
    m = order.size
    if m < 4:
        return order if m < 3 else _best_of_two(dist, order)
    # Point m is the dummy end: distance 0 to every point, so the route's free end costs 0.
    padded = np.zeros((m + 1, m + 1))
    padded[:m, :m] = dist
    i = np.arange(1, m)[:, None]
    j = np.arange(1, m)[None, :]
    movable = j > i
    while True:
        path = np.append(order, m)
        before, first = path[:-2], path[1:-1]  # (m-1,): the edge into position i
        last, after = path[1:-1], path[2:]  # (m-1,): the edge out of position j
        gain = (
            padded[before[:, None], last[None, :]]
            + padded[first[:, None], after[None, :]]
            - padded[before, first][:, None]
            - padded[last, after][None, :]
        )
        gain = np.where(movable, gain, 0.0)
        best = int(np.argmin(gain))
        if gain.flat[best] >= -tolerance:
            return order
        a, b = divmod(best, m - 1)
        order[a + 1 : b + 2] = order[a + 1 : b + 2][::-1]


def _best_of_two(dist: np.ndarray, order: np.ndarray) -> np.ndarray:
    """Three points: visit the nearer of the two first."""
    flipped = np.array([order[0], order[2], order[1]])
    return flipped if route_length(dist, flipped) < route_length(dist, order) else order


def exact_open_route(dist: np.ndarray) -> np.ndarray:
    """The shortest open route from point 0 (Held-Karp), for a handful of points.

    ``cost[S, j]`` is the length of the shortest route from 0 through the point set ``S``
    (a bit mask over points 1..m-1) ending at ``j ∈ S``; it is filled from the sets
    ``S \\ {j}``, one vectorised expression per set size.

    **Shapes:** ``dist (m, m)`` → ``(m,)``.
    """
    m = dist.shape[0]
    if m <= 2:
        return np.arange(m, dtype=np.int64)
    p = m - 1  # points 1..m-1 are bits 0..p-1
    sets = np.arange(1 << p)
    member = (sets[:, None] >> np.arange(p)[None, :]) & 1 == 1  # (2^p, p)
    cost = np.full((1 << p, p), np.inf)
    parent = np.full((1 << p, p), -1, dtype=np.int64)
    inner = dist[1:, 1:]
    singles = 1 << np.arange(p)
    cost[singles, np.arange(p)] = dist[0, 1:]
    size = member.sum(axis=1)
    for k in range(2, p + 1):
        # Every (set of size k, its member j) pair at once: reach j last, from the
        # cheapest last stop of the set without j.
        group, j = np.nonzero(member & (size == k)[:, None])  # (G,), (G,)
        previous = group & ~(1 << j)
        through = cost[previous] + inner[:, j].T  # (G, p): last stop before j
        best = np.argmin(through, axis=1)
        cost[group, j] = through[np.arange(group.size), best]
        parent[group, j] = best
    full = (1 << p) - 1
    end = int(np.argmin(cost[full]))
    order = [end]
    mask = full
    while parent[mask, order[-1]] >= 0:
        last = order[-1]
        order.append(int(parent[mask, last]))
        mask &= ~(1 << last)
    return np.array([0] + [point + 1 for point in reversed(order)], dtype=np.int64)


def solve_open_route(dist: np.ndarray) -> np.ndarray:
    """A short open route from point 0 through all points of ``dist`` ``(m, m)``
    (symmetric, finite): exact up to :data:`EXACT_ROUTE_POINTS` points, else
    nearest neighbour + 2-opt. Returns the ``(m,)`` visiting order, ``order[0] == 0``."""
    if dist.shape[0] <= EXACT_ROUTE_POINTS:
        return exact_open_route(dist)
    return two_opt(dist, nearest_neighbour_route(dist))
