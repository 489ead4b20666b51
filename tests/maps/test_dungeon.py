"""Tests of the dungeon generator and of map_statistics, checked against the benchmark maps."""

from __future__ import annotations

import hashlib
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grate.maps import DungeonConfig, GridMap, generate_dungeon, map_statistics

TILE = 16
BORDER_PX = 2 * TILE


def check_dungeon(m: GridMap, width: int, height: int, config: DungeonConfig = DungeonConfig()) -> dict:
    """Asserts the structural guarantees of a generated map; returns its statistics."""
    assert m.free.shape == (height, width)
    stats = map_statistics(m.free)
    lo, hi = config.free_fraction
    assert lo <= m.free_fraction <= hi
    assert stats["components"] == 1
    # No free pixel within two tiles of any edge.
    assert stats["border_px"] >= BORDER_PX
    # Corridors at least two tiles wide: free space is a union of 32 x 32 px squares.
    assert stats["block_union"]
    assert stats["min_width_px"] >= 2 * TILE
    x, y = m.start
    assert m.free[y - 8 : y + 8, x - 8 : x + 8].all(), "save_map needs a free 16x16 block"
    assert (x - 8) % TILE == 0 and (y - 8) % TILE == 0, "starts are tile centres"
    return stats


def test_same_seed_same_map():
    a, b = generate_dungeon(11), generate_dungeon(11)
    np.testing.assert_array_equal(a.free, b.free)
    assert a.start == b.start
    assert a.name == b.name == "dungeon_11"


def test_reference_size_maps_are_pinned():
    # Digest of these seeds' 640 x 480 maps (free pixels, then start) taken before maps of any
    # size were split into sectors: training and benchmark results depend on them.
    digest = hashlib.sha256()
    for seed in [0, 1, 2, 3, 7, 42, 1234, 99999]:
        m = generate_dungeon(seed)
        digest.update(np.packbits(m.free).tobytes())
        digest.update(repr(m.start).encode())
    assert digest.hexdigest() == "532c399e2532d5cf84d8b6484ab0146952499f62ae1c202bfe25ca7598505469"


def interior_density(m: GridMap) -> tuple[float, float]:
    """Free fraction and rooms per 1000 tiles of the interior (inside the border frame: a
    frame of fixed width is a larger share of a small map, so whole-map figures differ)."""
    tiles = (m.width // TILE - 4) * (m.height // TILE - 4)
    return float(m.free.sum()) / (tiles * TILE * TILE), map_statistics(m.free)["rooms"] / tiles * 1000.0


def test_large_maps_keep_the_reference_statistics():
    """2000 x 2000 maps are one connected region with the corridors, border and start of the
    reference maps, and the free fraction and rooms per area of the 640 x 480 maps."""
    reference = np.array([interior_density(generate_dungeon(seed)) for seed in range(100)]).mean(axis=0)
    large = []
    for seed in range(3):
        m = generate_dungeon(seed, 2000, 2000)
        check_dungeon(m, 2000, 2000)  # one connected component among the checks
        large.append(interior_density(m))
    free, rooms = np.mean(large, axis=0)
    assert abs(free / reference[0] - 1.0) < 0.08, (free, reference[0])
    assert abs(rooms / reference[1] - 1.0) < 0.15, (rooms, reference[1])


def test_different_seeds_differ():
    maps = [generate_dungeon(s) for s in range(5)]
    assert len({m.free.tobytes() for m in maps}) == 5


def test_default_size():
    m = generate_dungeon(0)
    assert (m.width, m.height) == (640, 480)


def test_statistics_over_seeds_match_benchmark_ranges():
    stats = [check_dungeon(generate_dungeon(seed), 640, 480) for seed in range(50)]
    fractions = np.array([s["free_fraction"] for s in stats])
    # The benchmark set: median 0.227, 10th-90th percentile 0.18-0.27.
    assert 0.19 < np.median(fractions) < 0.26
    assert all(1 <= s["rooms"] <= 8 for s in stats)
    # Most benchmark maps (88 %) have loops.
    assert np.mean([s["holes"] > 0 for s in stats]) >= 0.7


def test_structure_checks_hold_for_benchmark_maps(benchmark_maps):
    # The guarantees tested on generated maps are true of every benchmark map.
    for m in benchmark_maps:
        s = map_statistics(m.free)
        assert s["components"] == 1, m.name
        assert s["border_px"] >= BORDER_PX, m.name
        assert s["block_union"] and s["min_width_px"] == 2 * TILE, m.name
        assert 1 <= s["rooms"] <= 7, m.name


@pytest.mark.parametrize("size", [(650, 490), (128, 128), (1000, 200), (203, 777)])
def test_sizes_not_multiple_of_tile(size):
    width, height = size
    m = generate_dungeon(4, width, height)
    check_dungeon(m, width, height)
    # Pixels of the partial tile at the right and bottom are obstacle.
    assert not m.free[:, (width // TILE) * TILE :].any()
    assert not m.free[(height // TILE) * TILE :, :].any()


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(min_value=0, max_value=2**63 - 1),
    width=st.integers(min_value=128, max_value=900),
    height=st.integers(min_value=128, max_value=900),
)
def test_property_any_seed_and_size(seed, width, height):
    m = generate_dungeon(seed, width, height)
    check_dungeon(m, width, height)
    again = generate_dungeon(seed, width, height)
    np.testing.assert_array_equal(m.free, again.free)
    assert m.start == again.start


@pytest.mark.parametrize("size", [(127, 480), (640, 100), (0, 0)])
def test_too_small_raises(size):
    with pytest.raises(ValueError, match=r"too small.*at least 128x128 px"):
        generate_dungeon(0, *size)


def test_negative_seed_raises():
    with pytest.raises(ValueError, match="non-negative"):
        generate_dungeon(-1)


def test_config_is_used():
    config = DungeonConfig(room_count=(1, 1), loop_probability=0.0, free_fraction=(0.0, 1.0))
    for seed in range(10):
        s = map_statistics(generate_dungeon(seed, config=config).free)
        assert s["holes"] == 0 and s["rooms"] == 1


def test_config_validation():
    with pytest.raises(ValueError, match="room_side"):
        DungeonConfig(room_side=(10, 4))
    with pytest.raises(ValueError, match="free_fraction"):
        DungeonConfig(free_fraction=(0.5, 1.5))
    with pytest.raises(ValueError, match="loop_probability"):
        DungeonConfig(loop_probability=2.0)
    with pytest.raises(ValueError, match="tile_size"):
        DungeonConfig(tile_size=0)


def test_generation_is_fast():
    generate_dungeon(0)
    t0 = time.perf_counter()
    for seed in range(50):
        generate_dungeon(seed)
    per_map = (time.perf_counter() - t0) / 50
    assert per_map < 0.05, f"{per_map * 1000:.1f} ms per map"


def test_map_statistics_on_a_ring():
    free = np.zeros((160, 160), dtype=bool)
    free[32:128, 32:128] = True
    free[64:96, 64:96] = False
    s = map_statistics(free)
    assert s["components"] == 1 and s["holes"] == 1
    assert s["border_px"] == 32 and s["block_union"] and s["min_width_px"] == 32
    assert s["extent_px"] == (96, 96)
    assert s["rooms"] == 0  # no 64 x 64 px square fits in a 32 px wide ring


def test_map_statistics_narrow_passage():
    free = np.zeros((100, 100), dtype=bool)
    free[20:80, 20:40] = True
    free[20:80, 60:80] = True
    free[45:55, 40:60] = True  # a 10 px wide link
    s = map_statistics(free, tile_size=10)
    assert s["components"] == 1 and s["holes"] == 0
    assert s["min_width_px"] == 10 and not s["block_union"]
