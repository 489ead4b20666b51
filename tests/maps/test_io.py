"""Tests of grate.maps.io: the benchmark PNG format, greyscale maps and every error case."""

from __future__ import annotations

import re
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from scipy import ndimage

from grate.maps import (
    FREE_COLOR,
    OBSTACLE_COLOR,
    START_COLOR,
    GridMap,
    MapFormatError,
    generate_dungeon,
    load_map,
    save_map,
)

H, W = 96, 128


def format_image(marker: tuple[int, int] | None = (40, 32)) -> np.ndarray:
    """A small (H, W, 4) map in the benchmark format: free box x 32..95, y 16..79."""
    img = np.empty((H, W, 4), dtype=np.uint8)
    img[..., :3] = OBSTACLE_COLOR
    img[..., 3] = 255
    img[16:80, 32:96, :3] = FREE_COLOR
    if marker is not None:
        x0, y0 = marker
        img[y0 : y0 + 16, x0 : x0 + 16, :3] = START_COLOR
    return img


def write(tmp_path: Path, img: np.ndarray, name: str = "map.png") -> Path:
    path = tmp_path / name
    iio.imwrite(path, img, extension=".png")
    return path


def expect_error(path: Path, pattern: str, **kwargs) -> str:
    with pytest.raises(MapFormatError) as info:
        load_map(path, **kwargs)
    message = str(info.value)
    assert str(path) in message, "the message must name the file"
    assert re.search(pattern, message), message
    return message


# --- the benchmark format -------------------------------------------------------------


def test_load_format_map(tmp_path):
    path = write(tmp_path, format_image(marker=(40, 32)), "small_map.png")
    m = load_map(path)
    assert isinstance(m, GridMap)
    assert m.free.shape == (H, W) and m.free.dtype == bool
    assert m.start == (48, 40)  # block centre (x0 + 8, y0 + 8)
    assert m.name == "small_map"
    expected = np.zeros((H, W), dtype=bool)
    expected[16:80, 32:96] = True
    np.testing.assert_array_equal(m.free, expected)


def test_load_rgb_without_alpha(tmp_path):
    path = write(tmp_path, format_image()[..., :3])
    assert load_map(path).start == (48, 40)


def test_marker_counts_as_free_even_where_it_covers_obstacle(tmp_path):
    # A marker straddling the edge of free space still touches it; all its pixels are free.
    path = write(tmp_path, format_image(marker=(24, 32)))
    m = load_map(path)
    assert m.free[32:48, 24:40].all()
    assert m.start == (32, 40)


def test_start_overrides_marker(tmp_path):
    path = write(tmp_path, format_image())
    assert load_map(path, start=(90, 70)).start == (90, 70)
    # With a given start the marker is not needed at all.
    assert load_map(write(tmp_path, format_image(marker=None), "nomark.png"), start=(33, 17)).start == (33, 17)


def test_benchmark_map_matches_reference_marker(benchmark_dir):
    path = benchmark_dir / "img_9800.png"
    m = load_map(path)
    rgb = iio.imread(path)[..., :3]
    ys, xs = np.nonzero(np.all(rgb == START_COLOR, axis=2))
    assert (m.width, m.height) == (640, 480)
    assert m.start == (xs.min() + 8, ys.min() + 8)
    assert m.name == "img_9800"


def test_all_benchmark_maps_load(benchmark_maps):
    assert len(benchmark_maps) == 200
    assert [m.name for m in benchmark_maps[:2]] == ["img_9800", "img_9801"]
    for m in benchmark_maps:
        assert m.free.shape == (480, 640), m.name
        x, y = m.start
        assert m.free[y, x], m.name
        assert m.free[y - 8 : y + 8, x - 8 : x + 8].all(), m.name
        _, regions = ndimage.label(m.free)
        assert regions == 1, m.name
        assert 0.11 < m.free_fraction < 0.35, m.name


# --- round trips ----------------------------------------------------------------------


def test_save_writes_the_format(tmp_path):
    m = generate_dungeon(3)
    path = save_map(m, tmp_path / "d.png")
    assert path == tmp_path / "d.png"
    raw = iio.imread(path)
    assert raw.shape == (480, 640, 4) and raw.dtype == np.uint8
    assert (raw[..., 3] == 255).all()
    colours = {tuple(int(v) for v in c) for c in np.unique(raw[..., :3].reshape(-1, 3), axis=0)}
    assert colours == {OBSTACLE_COLOR, FREE_COLOR, START_COLOR}
    x, y = m.start
    marker = np.all(raw[..., :3] == START_COLOR, axis=2)
    assert marker.sum() == 256 and marker[y - 8 : y + 8, x - 8 : x + 8].all()


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_round_trip_generated(tmp_path, seed):
    m = generate_dungeon(seed, 400, 320)
    back = load_map(save_map(m, tmp_path / f"{m.name}.png"))
    np.testing.assert_array_equal(back.free, m.free)
    assert back.start == m.start
    assert back.name == m.name


def test_round_trip_benchmark(tmp_path, benchmark_dir):
    m = load_map(benchmark_dir / "img_9801.png")
    back = load_map(save_map(m, tmp_path / "copy.png"))
    np.testing.assert_array_equal(back.free, m.free)
    assert back.start == m.start


def test_save_without_png_extension(tmp_path):
    m = generate_dungeon(5)
    assert load_map(save_map(m, tmp_path / "map.bin")).start == m.start


def test_save_rejects_start_near_edge(tmp_path):
    free = np.ones((40, 40), dtype=bool)
    with pytest.raises(MapFormatError, match=r"free 16x16 px block.*leaves"):
        save_map(GridMap(free, (3, 20), "edge"), tmp_path / "edge.png")


def test_save_rejects_start_next_to_obstacle(tmp_path):
    free = np.ones((40, 40), dtype=bool)
    free[:, 25:] = False
    with pytest.raises(MapFormatError, match=r"free 16x16 px block.*overlaps obstacles"):
        save_map(GridMap(free, (20, 20), "wall"), tmp_path / "wall.png")


# --- greyscale and other occupancy images ---------------------------------------------


def grey_image() -> np.ndarray:
    img = np.zeros((50, 60), dtype=np.uint8)
    img[10:40, 5:30] = 255
    img[20, 40:50] = 128  # just above the threshold: free
    img[21, 40:50] = 127  # the threshold itself: obstacle
    return img


def test_load_greyscale_with_start(tmp_path):
    m = load_map(write(tmp_path, grey_image(), "grey.png"), start=(10, 15))
    np.testing.assert_array_equal(m.free, grey_image() > 127)
    assert m.start == (10, 15) and m.name == "grey"


def test_load_binary_and_16_bit(tmp_path):
    binary = grey_image() > 127
    m = load_map(write(tmp_path, binary, "bin.png"), start=(10, 15))
    np.testing.assert_array_equal(m.free, binary)
    wide = binary.astype(np.uint16) * 65535
    m16 = load_map(write(tmp_path, wide, "g16.png"), start=(10, 15))
    np.testing.assert_array_equal(m16.free, binary)


def test_load_colour_occupancy_with_start(tmp_path):
    img = np.zeros((30, 30, 3), dtype=np.uint8)
    img[5:25, 5:25] = (250, 250, 250)
    img[10:12, 10:12] = (255, 0, 0)  # luminance 76: obstacle
    img[14:16, 14:16] = (0, 255, 0)  # luminance 150: free
    m = load_map(write(tmp_path, img), start=(6, 6))
    assert m.free[6, 6] and not m.free[10, 10] and m.free[14, 14] and not m.free[0, 0]


def test_greyscale_without_start(tmp_path):
    expect_error(write(tmp_path, grey_image()), r"greyscale.*start=\(x, y\)")


def test_greyscale_start_on_obstacle(tmp_path):
    expect_error(write(tmp_path, grey_image()), r"obstacle", start=(0, 0))


def test_greyscale_without_free_space(tmp_path):
    expect_error(write(tmp_path, np.full((20, 20), 100, np.uint8)), r"no free space", start=(1, 1))


# --- errors in the format -------------------------------------------------------------


def test_missing_file(tmp_path):
    expect_error(tmp_path / "nope.png", r"not found")


def test_directory_is_not_a_map(tmp_path):
    expect_error(tmp_path, r"not a file")


def test_text_file_named_png(tmp_path):
    path = tmp_path / "text.png"
    path.write_text("this is not an image\n")
    expect_error(path, r"cannot be read as an image")


def test_truncated_png(tmp_path):
    path = write(tmp_path, format_image())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    expect_error(path, r"cannot be read as an image")


def test_colours_outside_format(tmp_path):
    img = format_image()
    img[50, 60, :3] = (10, 20, 30)
    img[51, 60, :3] = (10, 20, 30)
    message = expect_error(write(tmp_path, img), r"2 pixels have colours outside")
    assert "(10, 20, 30)" in message and "x=60, y=50" in message and "start=(x, y)" in message


def test_colours_outside_format_read_as_grey_with_start(tmp_path):
    img = format_image()
    img[50, 60, :3] = (10, 20, 30)
    m = load_map(write(tmp_path, img), start=(40, 20))
    assert not m.free[50, 60] and m.free[50, 61]


def test_no_marker(tmp_path):
    expect_error(write(tmp_path, format_image(marker=None)), r"no start marker")


def test_two_markers(tmp_path):
    img = format_image(marker=(40, 32))
    img[56:72, 70:86, :3] = START_COLOR
    expect_error(write(tmp_path, img), r"2 separate start-marker regions")


def test_touching_markers(tmp_path):
    img = format_image(marker=(40, 32))
    img[32:48, 56:72, :3] = START_COLOR
    expect_error(write(tmp_path, img), r"32x16 px region.*2 touching marker blocks")


def test_marker_of_wrong_size(tmp_path):
    img = format_image(marker=None)
    img[30:40, 40:50, :3] = START_COLOR
    expect_error(write(tmp_path, img), r"10x10 px region")


def test_marker_touching_free_space_only_diagonally(tmp_path):
    img = format_image(marker=None)
    img[0:16, 16:32, :3] = START_COLOR  # its corner pixel (31, 15) meets free (32, 16) diagonally
    expect_error(write(tmp_path, img), r"does not touch free space")
    img[16:32, 16:32, :3] = START_COLOR  # now it shares an edge with free space
    img[0:16, 16:32, :3] = OBSTACLE_COLOR
    assert load_map(write(tmp_path, img, "ok.png")).start == (24, 24)


def test_no_free_space(tmp_path):
    img = format_image(marker=(40, 32))
    img[16:80, 32:96, :3] = OBSTACLE_COLOR
    img[32:48, 40:56, :3] = START_COLOR
    expect_error(write(tmp_path, img), r"no free space")


def test_marker_not_touching_free_space(tmp_path):
    img = format_image(marker=None)
    img[0:16, 0:16, :3] = START_COLOR
    expect_error(write(tmp_path, img), r"does not touch free space")


def test_given_start_outside_map(tmp_path):
    path = write(tmp_path, format_image())
    expect_error(path, r"outside the 128x96 map", start=(128, 5))
    expect_error(path, r"outside", start=(-1, 20))


def test_given_start_on_obstacle(tmp_path):
    expect_error(write(tmp_path, format_image()), r"obstacle", start=(2, 2))


def test_given_start_not_a_pair(tmp_path):
    expect_error(write(tmp_path, format_image()), r"pair of integers", start=("a", 3))


def test_error_is_a_value_error():
    assert issubclass(MapFormatError, ValueError)
