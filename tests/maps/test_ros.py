"""Tests of grate.maps.ros and grate.maps.occupancy: map_server semantics, every malformed
file, starts, conservative resampling and the ground truth of a ROS map."""

from __future__ import annotations

import re
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from grate.maps import (
    FolderMapSet,
    GridMap,
    MapFormatError,
    OccupancyGrid,
    load_map,
    make_map_set,
    read_map_yaml,
    read_starts,
    resample_ranks,
)
from grate.maps.occupancy import RANK_FREE, RANK_OCCUPIED, RANK_UNKNOWN, occupancy_ranks

ROS_DIR = Path(__file__).resolve().parents[2] / ".." / "shared" / "maps" / "ros"
STARTS = Path(__file__).resolve().parents[2] / "benchmarks" / "ros_starts.yaml"

BASE = {
    "image": "room.pgm",
    "resolution": 0.05,
    "origin": [-1.0, -2.0, 0.0],
    "negate": 0,
    "occupied_thresh": 0.65,
    "free_thresh": 0.196,
}


def room_image(h: int = 60, w: int = 80) -> np.ndarray:
    """A walled room (254 free inside, 0 walls) in a field of unknown grey (205)."""
    img = np.full((h, w), 205, dtype=np.uint8)
    img[10:50, 10:70] = 0
    img[12:48, 12:68] = 254
    return img


def write_map(tmp_path: Path, image: np.ndarray | None = None, name: str = "room", text: str | None = None, **fields) -> Path:
    meta = {**BASE, "image": f"{name}.pgm", **fields}
    if image is None:
        image = room_image()
    if image is not False:
        iio.imwrite(tmp_path / meta["image"], image)
    path = tmp_path / f"{name}.yaml"
    if text is None:
        lines = [f"{k}: {v}" for k, v in meta.items() if v is not None]
        text = "\n".join(lines) + "\n"
    path.write_text(text)
    return path


def expect_error(path: Path, field: str, **kwargs) -> str:
    with pytest.raises(MapFormatError) as info:
        read_map_yaml(path) if not kwargs else load_map(path, **kwargs)
    message = str(info.value)
    assert str(path) in message, message
    assert field in message, message
    return message


# --- map_server semantics ---------------------------------------------------------------


def test_trinary_values_and_row_order(tmp_path):
    img = room_image()
    img[12, 12] = 100  # p = 0.61: between the thresholds -> unknown
    grid = read_map_yaml(write_map(tmp_path, img))
    assert isinstance(grid, OccupancyGrid) and grid.data.dtype == np.int8
    assert grid.data.shape == (60, 80) and grid.resolution == 0.05 and grid.origin == (-1.0, -2.0)
    image_view = grid.image()  # row 0 at the top, as the PGM
    assert image_view[30, 30] == 0 and image_view[10, 10] == 100 and image_view[0, 0] == -1
    assert image_view[12, 12] == -1
    # Row 0 of the grid is the image's bottom row.
    assert np.array_equal(grid.data[0], image_view[-1])
    assert grid.cell(-1.0 + 30 * 0.05 + 0.01, -2.0 + (59 - 30) * 0.05 + 0.01) == (29, 30)


def test_free_threshold_decides_grey(tmp_path):
    # 205 -> p = 0.196: unknown with free_thresh 0.196 (strict <), free with 0.25 (depot's).
    assert (read_map_yaml(write_map(tmp_path, name="a")).image()[0, 0]) == -1
    assert (read_map_yaml(write_map(tmp_path, name="b", free_thresh=0.25)).image()[0, 0]) == 0


def test_negate_flips_the_probability(tmp_path):
    grid = read_map_yaml(write_map(tmp_path, negate=1))
    assert grid.image()[30, 30] == 100 and grid.image()[10, 10] == 0


def test_scale_mode_and_alpha(tmp_path):
    rgba = np.zeros((4, 4, 4), dtype=np.uint8)
    rgba[..., :3] = 255  # p = 0 -> free
    rgba[..., 3] = 255
    rgba[0, 0, :3] = 0  # occupied
    rgba[0, 1, :3] = 128  # p = 0.498: between 0.196 and 0.65 -> round(100 * 0.302 / 0.454) = 66
    rgba[0, 2, 3] = 0  # transparent -> unknown in scale mode
    iio.imwrite(tmp_path / "s.png", rgba)
    grid = read_map_yaml(write_map(tmp_path, image=False, name="s", text=(
        "image: s.png\nmode: scale\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n")))
    top = grid.image()[0]
    p = (255 - 128) / 255
    assert top[0] == 100 and top[1] == round(100 * (p - 0.196) / (0.65 - 0.196)) and top[2] == -1 and top[3] == 0


def test_raw_mode(tmp_path):
    img = np.array([[0, 50, 100, 200]], dtype=np.uint8)
    grid = read_map_yaml(write_map(tmp_path, img, mode="raw"))
    assert grid.image()[0].tolist() == [0, 50, 100, -1]


# --- malformed files ----------------------------------------------------------------


@pytest.mark.parametrize("field", ["image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh"])
def test_missing_field(tmp_path, field):
    iio.imwrite(tmp_path / "room.pgm", room_image())
    path = tmp_path / "room.yaml"
    path.write_text("".join(f"{k}: {v}\n" for k, v in BASE.items() if k != field))
    assert re.search(f"missing field '{field}'", expect_error(path, field))


@pytest.mark.parametrize(
    "fields, field",
    [
        ({"resolution": "abc"}, "resolution"),
        ({"resolution": 0}, "resolution"),
        ({"resolution": -0.05}, "resolution"),
        ({"origin": "[1, 2]"}, "origin"),
        ({"origin": "[1, x, 0]"}, "origin"),
        ({"origin": "[0, 0, 0.5]"}, "origin"),
        ({"negate": 2}, "negate"),
        ({"occupied_thresh": "high"}, "occupied_thresh"),
        ({"free_thresh": 0.7}, "free_thresh"),
        ({"occupied_thresh": 1.5}, "occupied_thresh"),
        ({"mode": "fancy"}, "mode"),
    ],
)
def test_wrong_field(tmp_path, fields, field):
    expect_error(write_map(tmp_path, **fields), field)


def test_image_field_must_be_a_file_name(tmp_path):
    iio.imwrite(tmp_path / "room.pgm", room_image())
    path = tmp_path / "room.yaml"
    path.write_text("".join(f"{k}: {v if k != 'image' else [1, 2]}\n" for k, v in BASE.items()))
    expect_error(path, "image")


def test_thresholds_out_of_order(tmp_path):
    message = expect_error(write_map(tmp_path, free_thresh=0.8, occupied_thresh=0.6), "free_thresh")
    assert "out of order" in message


def test_missing_and_unreadable_image(tmp_path):
    expect_error(write_map(tmp_path, image=False, name="gone"), "image")
    path = write_map(tmp_path, image=False, name="junk")
    (tmp_path / "junk.pgm").write_bytes(b"not an image")
    expect_error(path, "image")


def test_not_a_mapping_and_bad_yaml(tmp_path):
    expect_error(write_map(tmp_path, name="list", text="- 1\n- 2\n"), "mapping")
    expect_error(write_map(tmp_path, name="bad", text="image: [unclosed\n"), "YAML")
    with pytest.raises(MapFormatError, match="not found"):
        read_map_yaml(tmp_path / "nope.yaml")


# --- starts and the ground truth --------------------------------------------------------


def centre(row: int, col: int, h: int = 60) -> tuple[float, float]:
    """Metres of the centre of image pixel (row, col) of the test room."""
    return -1.0 + (col + 0.5) * 0.05, -2.0 + (h - row - 0.5) * 0.05


def test_load_map_reads_a_yaml_with_a_metric_start(tmp_path):
    path = write_map(tmp_path)
    m = load_map(path, start=centre(30, 40))
    assert isinstance(m, GridMap) and m.is_metric and m.resolution == 0.1
    assert m.width % 4 == 0 and m.height % 4 == 0
    # The free room: 36 x 56 px at 0.05 m, i.e. 18 x 28 cells at 0.1 m (all aligned here).
    assert m.free.sum() == 18 * 28
    x, y = m.to_metres(*m.start)
    assert abs(x - centre(30, 40)[0]) < 0.1 and abs(y - centre(30, 40)[1]) < 0.1
    # A wall ring: the border of the grid is never free.
    assert not (m.free[0].any() or m.free[-1].any() or m.free[:, 0].any() or m.free[:, -1].any())


@pytest.mark.parametrize(
    "start, words",
    [((centre(5, 5)), "unknown space"), (centre(10, 30), "in a wall"), ((50.0, 0.0), "outside the map"),
     (centre(30, 30), "planner's 0.1 m scale"), (None, "no start marker"), ((1.0,), "pair of numbers")],
)
def test_bad_starts(tmp_path, start, words):
    img = room_image()
    img[31, 31] = 0  # shares a 0.1 m cell with pixel (30, 30), which is free
    path = write_map(tmp_path, img)
    with pytest.raises(MapFormatError) as info:
        load_map(path, start=start)
    assert str(path) in str(info.value) and words in str(info.value), str(info.value)


def test_free_space_not_connected_to_the_start_does_not_count(tmp_path):
    img = room_image()
    img[20:40, 40] = 0  # split the room in two, top to ... not bottom: still connected
    img[12:48, 40:42] = 0  # now a full wall
    m = load_map(write_map(tmp_path, img), start=centre(30, 20))
    left_only = m.free.sum()
    assert 0 < left_only < 18 * 28 and not m.free[:, m.to_pixel(*centre(30, 60))[0]].any()


def test_conservative_resampling_of_a_map_at_0_03_m(tmp_path):
    img = np.full((100, 100), 254, dtype=np.uint8)
    img[50, 50] = 0  # one occupied 3 cm pixel
    path = write_map(tmp_path, img, resolution=0.03, origin="[0, 0, 0]")
    m = load_map(path, start=(0.5, 0.5))
    col, row = m.to_pixel(50.5 * 0.03, (100 - 50.5) * 0.03)
    assert not m.free[row, col]
    assert m.free.sum() > 0.9 * (100 * 0.03 / 0.1) ** 2 - 40


def test_resample_matches_a_brute_force_reference():
    rng = np.random.default_rng(0)
    ranks = rng.choice([RANK_FREE, RANK_UNKNOWN, RANK_OCCUPIED], size=(37, 41), p=[0.8, 0.1, 0.1]).astype(np.uint8)
    src_res, src_origin = 0.03, (0.013, -0.2)
    dst_res, dst_origin, shape = 0.1, (-0.05, -0.25), (14, 15)
    out = resample_ranks(ranks, src_res, src_origin, dst_res, dst_origin, shape, outside=RANK_OCCUPIED)
    for r in range(shape[0]):
        for c in range(shape[1]):
            x0, y0 = dst_origin[0] + c * dst_res, dst_origin[1] + r * dst_res
            x1, y1 = x0 + dst_res, y0 + dst_res
            cols = [j for j in range(-5, 50) if src_origin[0] + j * src_res < x1 - 1e-9 and src_origin[0] + (j + 1) * src_res > x0 + 1e-9]
            rows = [i for i in range(-5, 50) if src_origin[1] + i * src_res < y1 - 1e-9 and src_origin[1] + (i + 1) * src_res > y0 + 1e-9]
            values = [ranks[i, j] if 0 <= i < 37 and 0 <= j < 41 else RANK_OCCUPIED for i in rows for j in cols]
            assert out[r, c] == max(values), (r, c)


def test_resample_identity_and_halving():
    ranks = np.array([[0, 0, 1, 0], [0, 2, 0, 0]], dtype=np.uint8)
    assert np.array_equal(resample_ranks(ranks, 0.1, (0, 0), 0.1, (0, 0), (2, 4)), ranks)
    half = resample_ranks(ranks, 0.05, (0, 0), 0.1, (0, 0), (1, 2))
    assert half.tolist() == [[2, 1]]


def test_occupancy_ranks_thresholds():
    values = np.array([[-1, 0, 25, 26, 64, 65, 100]], dtype=np.int8)
    assert occupancy_ranks(values).tolist() == [[1, 0, 0, 1, 1, 2, 2]]


# --- folders of map_server maps ---------------------------------------------------------


def test_folder_of_yaml_maps_with_a_sidecar(tmp_path):
    write_map(tmp_path, name="a")
    write_map(tmp_path, name="b")
    (tmp_path / "starts.yaml").write_text(f"a: [{centre(30, 20)[0]}, {centre(30, 20)[1]}]\nb: [{centre(30, 50)[0]}, {centre(30, 50)[1]}]\n")
    maps = make_map_set(tmp_path)
    assert [m.name for m in maps] == ["a", "b"] and all(m.is_metric for m in maps)
    assert maps.get(1).start != maps.get(0).start


def test_folder_without_or_with_an_incomplete_sidecar(tmp_path):
    write_map(tmp_path, name="a")
    with pytest.raises(MapFormatError, match="no starts file"):
        FolderMapSet(tmp_path)
    side = tmp_path / "elsewhere.yml"
    side.write_text("b: [0, 0]\n")
    with pytest.raises(MapFormatError, match="no start for map 'a'") as info:
        FolderMapSet(tmp_path, starts=side)
    assert str(side) in str(info.value)
    side.write_text("a: [0, zero]\n")
    with pytest.raises(MapFormatError, match="must be \\[x, y\\]"):
        read_starts(side)


# --- the three navigation2 maps ---------------------------------------------------------


@pytest.fixture(scope="module")
def ros_dir() -> Path:
    if not (ROS_DIR / "depot.yaml").is_file():
        pytest.skip(f"ROS maps not found at {ROS_DIR}")
    return ROS_DIR


def test_the_ros_maps_load_with_the_documented_starts(ros_dir):
    maps = {m.name: m for m in FolderMapSet(ros_dir, starts=STARTS)}
    assert sorted(maps) == ["depot", "tb3_sandbox", "warehouse"]
    assert maps["depot"].free.shape == (156, 304) and maps["warehouse"].free.shape == (508, 304)
    for name, start in read_starts(STARTS).items():
        m = maps[name]
        assert m.resolution == 0.1 and m.free[m.start[1], m.start[0]]
        x, y = m.to_metres(*m.start)
        assert abs(x - start[0]) <= 0.1 and abs(y - start[1]) <= 0.1
    depot = read_map_yaml(ros_dir / "depot.yaml")
    assert depot.data.shape == (307, 604) and set(np.unique(depot.data)) <= {-1, 0, 100}
    assert (depot.data == 0).mean() > 0.9  # free_thresh 0.25: the grey shelf insides are free
