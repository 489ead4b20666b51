import itertools

import numpy as np
import pytest

from grate.planners.coverage import greedy_set_cover
from grate.planners.routing import (
    EXACT_ROUTE_POINTS,
    exact_open_route,
    nearest_neighbour_route,
    route_length,
    solve_open_route,
    two_opt,
)


def random_instance(rng, m):
    points = rng.uniform(0, 300, (m, 2))
    return np.hypot(*(points[:, None] - points[None]).transpose(2, 0, 1))


def brute_force(dist):
    m = dist.shape[0]
    return min(route_length(dist, np.array((0,) + p)) for p in itertools.permutations(range(1, m)))


def is_route(order, m):
    return order[0] == 0 and sorted(order.tolist()) == list(range(m))


@pytest.mark.parametrize("m", range(1, EXACT_ROUTE_POINTS + 1))
def test_exact_route_matches_brute_force(m):
    rng = np.random.default_rng(m)
    for _ in range(10):
        dist = random_instance(rng, m)
        order = exact_open_route(dist)
        assert is_route(order, m)
        assert route_length(dist, order) == pytest.approx(brute_force(dist), abs=1e-9)


def test_two_opt_improves_and_is_locally_optimal():
    rng = np.random.default_rng(0)
    for m in (4, 6, 8, 20, 40):
        dist = random_instance(rng, m)
        start = nearest_neighbour_route(dist)
        order = two_opt(dist, start)
        assert is_route(order, m)
        length = route_length(dist, order)
        assert length <= route_length(dist, start) + 1e-9
        if m <= 8:
            assert length >= brute_force(dist) - 1e-9
        # No single reversal (the free end included) shortens it any more.
        for i in range(1, m):
            for j in range(i + 1, m):
                moved = order.copy()
                moved[i : j + 1] = moved[i : j + 1][::-1]
                assert route_length(dist, moved) >= length - 1e-6


def test_solve_open_route_on_a_line():
    # Points on a line, start in the middle: go to the nearer end first, then sweep.
    x = np.array([50.0, 0.0, 10.0, 20.0, 90.0, 100.0, 60.0, 70.0, 80.0, 30.0, 40.0])
    dist = np.abs(x[:, None] - x[None, :])
    for solver in (solve_open_route, lambda d: two_opt(d, nearest_neighbour_route(d))):
        order = solver(dist)
        assert is_route(order, x.size)
        assert route_length(dist, order) == pytest.approx(150.0)


def test_greedy_set_cover():
    sees = np.array([[1, 0, 1], [1, 0, 0], [0, 1, 1], [0, 1, 0]], dtype=bool)
    assert greedy_set_cover(sees, np.ones(4)).tolist() == [0, 1]
    # Weights decide; seen elements (weight 0) count for nothing; `leave` stops early.
    assert greedy_set_cover(sees, np.array([0.0, 0.0, 5.0, 1.0])).tolist() == [1]
    assert greedy_set_cover(sees, np.array([3.0, 3.0, 1.0, 1.0]), leave=2.0).tolist() == [0]
    assert greedy_set_cover(sees, np.array([1.0, 1.0, 1.0, 1.0]), min_gain=3.0).tolist() == []
