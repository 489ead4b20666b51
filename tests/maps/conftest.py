"""Shared fixtures for the map tests."""

from __future__ import annotations

from pathlib import Path

import pytest

# The benchmark maps live beside the repository (see shared/maps/README.md), never in it.
BENCHMARK_DIR = Path(__file__).resolve().parents[2] / ".." / "shared" / "maps" / "dungeon" / "test"


@pytest.fixture(scope="session")
def benchmark_dir() -> Path:
    """Folder of the 200 benchmark dungeon maps; skips the test when it is absent."""
    if not BENCHMARK_DIR.is_dir() or not any(BENCHMARK_DIR.glob("*.png")):
        pytest.skip(f"benchmark maps not found at {BENCHMARK_DIR}")
    return BENCHMARK_DIR


@pytest.fixture(scope="session")
def benchmark_maps(benchmark_dir) -> list:
    """All benchmark maps, loaded once per test run (per worker under xdist)."""
    from grate.maps import load_map

    return [load_map(path) for path in sorted(benchmark_dir.glob("*.png"))]
