"""Tests of the map sets: folder order, cycling, caching and the generator set."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from grate.maps import (
    FolderMapSet,
    GeneratedMapSet,
    MapFormatError,
    MapSet,
    generate_dungeon,
    make_map_set,
    save_map,
)


@pytest.fixture
def folder(tmp_path):
    """A folder with maps b, a, c (saved in that order), an upper-case suffix and a stray file."""
    for seed, name in [(1, "b.png"), (2, "a.png"), (3, "c.PNG")]:
        save_map(generate_dungeon(seed, 256, 192), tmp_path / name)
    (tmp_path / "notes.txt").write_text("not a map")
    return tmp_path


def test_mapset_is_abstract():
    with pytest.raises(TypeError):
        MapSet()


def test_folder_sorted_order_and_length(folder):
    maps = FolderMapSet(folder)
    assert maps.is_finite and len(maps) == 3
    assert [m.name for m in maps] == ["a", "b", "c"]
    assert [p.name for p in maps.files] == ["a.png", "b.png", "c.PNG"]


def test_folder_cycles(folder):
    maps = FolderMapSet(folder)
    assert maps.get(4).name == maps.get(1).name == "b"
    assert maps.get(-1).name == "c"
    assert maps[3].name == "a"


def test_folder_count_limits(folder):
    maps = FolderMapSet(folder, count=2)
    assert len(maps) == 2 and [m.name for m in maps] == ["a", "b"]
    assert maps.get(2).name == "a"


def test_folder_content_matches_saved_map(folder):
    m = FolderMapSet(folder).get(0)
    original = generate_dungeon(2, 256, 192)
    np.testing.assert_array_equal(m.free, original.free)
    assert m.start == original.start


def test_folder_caches_and_protects(folder):
    maps = FolderMapSet(folder, cache_size=2)
    first = maps.get(0)
    assert maps.get(3) is first
    with pytest.raises(ValueError):
        first.free[0, 0] = True
    maps.get(1), maps.get(2)  # evicts map 0
    assert maps.get(0) is not first


def test_folder_missing(tmp_path):
    with pytest.raises(MapFormatError, match=r"map folder not found") as info:
        FolderMapSet(tmp_path / "absent")
    assert str(tmp_path / "absent") in str(info.value)


def test_folder_without_pngs(tmp_path):
    (tmp_path / "readme.txt").write_text("x")
    with pytest.raises(MapFormatError, match=r"holds no \.png files") as info:
        FolderMapSet(tmp_path)
    assert str(tmp_path) in str(info.value)


def test_folder_bad_file_reported_on_get(tmp_path):
    (tmp_path / "bad.png").write_text("not an image")
    maps = FolderMapSet(tmp_path)
    with pytest.raises(MapFormatError, match="bad.png"):
        maps.get(0)


def test_benchmark_folder(benchmark_dir):
    maps = FolderMapSet(benchmark_dir)
    assert len(maps) == 200
    assert maps.get(0).name == "img_9800" and maps.get(199).name == "img_9999"
    assert maps.get(200).name == "img_9800"
    assert [m.name for m in FolderMapSet(benchmark_dir, count=3)] == ["img_9800", "img_9801", "img_9802"]


def test_generated_endless():
    maps = GeneratedMapSet(seed=10, width=320, height=240)
    assert not maps.is_finite
    assert maps  # truth testing must not fall back on len()
    with pytest.raises(TypeError, match="endless"):
        len(maps)
    names = [m.name for m in itertools.islice(maps, 3)]
    assert names == ["dungeon_10", "dungeon_11", "dungeon_12"]
    m = maps.get(5)
    expected = generate_dungeon(15, 320, 240)
    np.testing.assert_array_equal(m.free, expected.free)
    assert m.start == expected.start
    with pytest.raises(IndexError):
        maps.get(-1)


def test_generated_finite_cycles():
    maps = GeneratedMapSet(seed=3, width=256, height=256, count=4)
    assert maps.is_finite and len(maps) == 4
    assert [m.name for m in maps] == ["dungeon_3", "dungeon_4", "dungeon_5", "dungeon_6"]
    assert maps.get(5).name == "dungeon_4" and maps.get(-1).name == "dungeon_6"


def test_generated_rejects_bad_arguments():
    with pytest.raises(ValueError, match="too small"):
        GeneratedMapSet(width=64, height=64)
    with pytest.raises(ValueError, match="count"):
        GeneratedMapSet(count=0)
    with pytest.raises(ValueError, match="seed"):
        GeneratedMapSet(seed=-2)


def test_make_map_set(folder):
    from_dir = make_map_set(dir=folder, count=2)
    assert isinstance(from_dir, FolderMapSet) and len(from_dir) == 2
    generated = make_map_set(seed=7, width=320, height=320)
    assert isinstance(generated, GeneratedMapSet) and not generated.is_finite
    assert generated.get(0).name == "dungeon_7" and generated.get(0).free.shape == (320, 320)
    assert len(make_map_set(count=5)) == 5
