"""Reading and writing occupancy maps as PNG images.

The benchmark format (the dungeon maps of ARiADNE / DRL_robot_exploration) is an RGB or
RGBA image with exactly three colours:

* obstacle ``(127, 127, 127)``
* free ``(195, 195, 194)``
* start marker ``(255, 216, 0)``: one solid 16 x 16 px block inside free space.

An alpha channel, if any, is ignored.

Plain greyscale or binary occupancy images are read too when the caller supplies the
start, with bright pixels (> 127 on a 0..255 scale) as free space.

ROS ``map_server`` maps (a ``.yaml`` file beside a PGM or PNG) are read by
:mod:`grate.maps.ros` with map_server's semantics; their start is a pose in metres.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import imageio.v3 as iio
import numpy as np
from scipy import ndimage

from grate.maps.grid_map import GridMap, MapFormatError

__all__ = [
    "FREE_COLOR",
    "MARKER_SIZE",
    "OBSTACLE_COLOR",
    "START_COLOR",
    "load_map",
    "save_map",
]

logger = logging.getLogger(__name__)

OBSTACLE_COLOR: tuple[int, int, int] = (127, 127, 127)
FREE_COLOR: tuple[int, int, int] = (195, 195, 194)
START_COLOR: tuple[int, int, int] = (255, 216, 0)
MARKER_SIZE: int = 16
"""Side of the square start-marker block in pixels."""

# Greyscale threshold for occupancy images: strictly brighter is free. 127 keeps the
# benchmark obstacle grey (127) occupied and its free grey (~195) free.
_FREE_THRESHOLD = 127.0

PathLike = str | os.PathLike


def _read_pixels(path: Path) -> np.ndarray:
    """Reads the first frame of an image file as an array of shape (H, W) or (H, W, C)."""
    if not path.exists():
        raise MapFormatError(f"{path}: map file not found; check the path and the working directory")
    if not path.is_file():
        raise MapFormatError(f"{path}: is not a file (a directory?); pass the path of a PNG map image")
    try:
        pixels = np.asarray(iio.imread(path, index=0))
    except Exception as err:  # imageio raises OSError, ValueError, SyntaxError, ... by backend
        raise MapFormatError(
            f"{path}: cannot be read as an image ({type(err).__name__}: {err}); "
            "the file may be truncated or not an image at all; re-export it as a PNG"
        ) from err
    if pixels.ndim == 3 and pixels.shape[2] == 1:
        pixels = pixels[:, :, 0]
    if pixels.ndim not in (2, 3) or (pixels.ndim == 3 and pixels.shape[2] not in (2, 3, 4)):
        raise MapFormatError(
            f"{path}: unsupported image layout with array shape {pixels.shape}; "
            "expected a greyscale, grey+alpha, RGB or RGBA image"
        )
    if pixels.shape[0] == 0 or pixels.shape[1] == 0:
        raise MapFormatError(f"{path}: the image is empty (shape {pixels.shape})")
    return pixels


def _to_grey_255(pixels: np.ndarray) -> np.ndarray:
    """Converts any supported pixel array to float luminance on a 0..255 scale, shape (H, W)."""
    if pixels.dtype == bool:
        values = pixels.astype(np.float64) * 255.0
    elif np.issubdtype(pixels.dtype, np.integer):
        scale = 255.0 / float(np.iinfo(pixels.dtype).max) if pixels.dtype.itemsize > 1 else 1.0
        values = pixels.astype(np.float64) * scale
    else:
        values = pixels.astype(np.float64)
        # Float images conventionally hold 0..1; anything brighter is taken as 0..255.
        if np.nanmax(values) <= 1.0:
            values = values * 255.0
    if values.ndim == 2:
        return values
    channels = values.shape[2]
    if channels == 2:  # grey + alpha: alpha carries no occupancy
        return values[:, :, 0]
    rgb = values[:, :, :3]
    # ITU-R 601 luma, the weights scikit-image and Pillow use for colour-to-grey.
    return rgb @ np.array([0.299, 0.587, 0.114])


def _check_start(path: Path, start: tuple[int, int], free: np.ndarray) -> tuple[int, int]:
    """Validates a caller-given start against the free mask; returns it as ints."""
    try:
        x, y = (int(v) for v in start)
    except (TypeError, ValueError) as err:
        raise MapFormatError(f"{path}: start must be a pair of integers (x, y), got {start!r}") from err
    h, w = free.shape
    if not (0 <= x < w and 0 <= y < h):
        raise MapFormatError(
            f"{path}: start {(x, y)} lies outside the {w}x{h} map; give (x, y) with 0 <= x < {w} and 0 <= y < {h}"
        )
    if not free[y, x]:
        raise MapFormatError(f"{path}: start {(x, y)} is on an obstacle pixel; choose a free (bright) pixel")
    return x, y


def _colour_masks(pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Returns (obstacle, free, marker) masks if the image can be in the 3-colour format."""
    if pixels.ndim != 3 or pixels.shape[2] < 3 or pixels.dtype != np.uint8:
        return None
    # One packed 24-bit code per pixel makes each colour test a single comparison.
    rgb = pixels[:, :, :3].astype(np.uint32)
    code = (rgb[:, :, 0] << 16) | (rgb[:, :, 1] << 8) | rgb[:, :, 2]

    def match(colour: tuple[int, int, int]) -> np.ndarray:
        return code == ((colour[0] << 16) | (colour[1] << 8) | colour[2])

    return match(OBSTACLE_COLOR), match(FREE_COLOR), match(START_COLOR)


def _find_marker(path: Path, marker: np.ndarray, free: np.ndarray) -> tuple[int, int]:
    """Locates the single 16x16 start block and returns its centre (x0 + 8, y0 + 8)."""
    if not marker.any():
        raise MapFormatError(
            f"{path}: no start marker; the format needs one {MARKER_SIZE}x{MARKER_SIZE} px block of "
            f"colour {START_COLOR} inside free space, or pass start=(x, y) to load_map"
        )
    labels, count = ndimage.label(marker, structure=np.ones((3, 3), dtype=bool))
    boxes = ndimage.find_objects(labels)
    if count > 1:
        corners = ", ".join(f"({s[1].start}, {s[0].start})" for s in boxes[:5])
        raise MapFormatError(
            f"{path}: found {count} separate start-marker regions (top-left corners {corners}"
            f"{', ...' if count > 5 else ''}); keep exactly one {MARKER_SIZE}x{MARKER_SIZE} block "
            "or pass start=(x, y) to load_map"
        )
    rows, cols = boxes[0]
    h, w = rows.stop - rows.start, cols.stop - cols.start
    n_pixels = int(marker.sum())
    if (h, w) != (MARKER_SIZE, MARKER_SIZE) or n_pixels != MARKER_SIZE * MARKER_SIZE:
        hint = ""
        if n_pixels > MARKER_SIZE * MARKER_SIZE and n_pixels % (MARKER_SIZE * MARKER_SIZE) == 0:
            hint = f" (looks like {n_pixels // (MARKER_SIZE * MARKER_SIZE)} touching marker blocks)"
        raise MapFormatError(
            f"{path}: the start marker at ({cols.start}, {rows.start}) is a {w}x{h} px region of "
            f"{n_pixels} pixels{hint}; the format needs exactly one solid {MARKER_SIZE}x{MARKER_SIZE} "
            "block, or pass start=(x, y) to load_map"
        )
    # The block must share an edge with free space (4-neighbours, as free space is
    # 4-connected), else the robot would start walled in.
    r0, r1, c0, c1 = rows.start, rows.stop, cols.start, cols.stop
    sides = [
        free[r0 - 1, c0:c1] if r0 > 0 else (),
        free[r1, c0:c1] if r1 < free.shape[0] else (),
        free[r0:r1, c0 - 1] if c0 > 0 else (),
        free[r0:r1, c1] if c1 < free.shape[1] else (),
    ]
    if not any(np.any(side) for side in sides):
        raise MapFormatError(
            f"{path}: the start marker at ({cols.start}, {rows.start}) does not touch free space; "
            "move it into a free area or pass start=(x, y) to load_map"
        )
    half = MARKER_SIZE // 2
    return cols.start + half, rows.start + half


def load_map(path: PathLike, start: tuple[float, float] | None = None) -> GridMap:
    """Loads an occupancy map from an image file or a ROS ``map_server`` YAML file.

    A ``.yaml`` / ``.yml`` path is a map_server map (:func:`grate.maps.ros.load_ros_map`):
    ``start`` is then required and is ``(x, y)`` in **metres** in the map frame; the map is
    resampled to the planner's 0.1 m per pixel and carries its ``resolution`` and ``origin``.

    Benchmark-format images (three colours, see the module docstring) give free space from
    the free and marker colours, and the start from the marker block: its centre
    ``(x0 + 8, y0 + 8)`` for a block whose top-left pixel is ``(x0, y0)``. The reference
    implementation (ARiADNE) instead starts at the block's 128th pixel in row-major order,
    ``(x0 + 15, y0 + 7)``; both lie inside the block, grate uses the centre.

    Any other image (greyscale, binary, or colour outside the three colours) is read as an
    occupancy image when ``start`` is given: pixels brighter than 127 on a 0..255 scale,
    after conversion of colour to luminance, are free.

    Args:
        path: image file, usually a PNG.
        start: optional robot start ``(x, y)`` in pixels. Overrides the marker of a
            benchmark-format image; required for all other images. For a map_server YAML,
            the start in metres (required).

    Returns:
        A ``GridMap`` whose ``free`` has shape ``(H, W)`` and whose ``name`` is the file stem.

    Raises:
        MapFormatError: the file is missing or unreadable, has no free space, has colours
            outside the format (without ``start``), lacks a valid single start marker
            (without ``start``), or ``start`` is outside the map or on an obstacle.
    """
    path = Path(path)
    if path.suffix.lower() in (".yaml", ".yml"):
        from grate.maps.ros import load_ros_map

        return load_ros_map(path, start)
    pixels = _read_pixels(path)
    masks = _colour_masks(pixels)
    in_format = masks is not None and bool(np.all(masks[0] | masks[1] | masks[2]))

    if in_format:
        _, free_colour, marker = masks
        free = free_colour | marker
        if not free_colour.any():
            raise MapFormatError(
                f"{path}: the map has no free space (no pixel of colour {FREE_COLOR}); "
                "paint the free area in that colour"
            )
        if start is None:
            start_xy = _find_marker(path, marker, free_colour)
        else:
            start_xy = _check_start(path, start, free)
        return GridMap(free=free, start=start_xy, name=path.stem)

    if start is None:
        if masks is not None:
            bad = ~(masks[0] | masks[1] | masks[2])
            ys, xs = np.nonzero(bad)
            example = tuple(int(c) for c in pixels[ys[0], xs[0], :3])
            raise MapFormatError(
                f"{path}: {int(bad.sum())} pixels have colours outside the map format, e.g. "
                f"{example} at (x={int(xs[0])}, y={int(ys[0])}); allowed are obstacle {OBSTACLE_COLOR}, "
                f"free {FREE_COLOR} and start marker {START_COLOR}. Repaint them, or pass start=(x, y) "
                "to read the image as greyscale occupancy (brighter than 127 is free)"
            )
        kind = "greyscale" if pixels.ndim == 2 or pixels.shape[2] == 2 else f"{pixels.dtype} colour"
        raise MapFormatError(
            f"{path}: a {kind} image is not in the 3-colour map format and has no start marker; "
            "pass start=(x, y) to read it as occupancy (brighter than 127 is free)"
        )

    free = _to_grey_255(pixels) > _FREE_THRESHOLD
    if not free.any():
        raise MapFormatError(
            f"{path}: the map has no free space (no pixel brighter than 127); free space must be bright"
        )
    start_xy = _check_start(path, start, free)
    return GridMap(free=free, start=start_xy, name=path.stem)


def save_map(grid_map: GridMap, path: PathLike) -> Path:
    """Writes a map in the benchmark format (RGBA PNG, three colours, 16x16 start block).

    The marker block has its top-left pixel at ``(x - 8, y - 8)`` for start ``(x, y)``,
    so ``load_map`` of the written file reproduces ``free`` and ``start`` exactly.

    Args:
        grid_map: the map; ``free`` has shape ``(H, W)``.
        path: output file; written as PNG whatever its extension.

    Returns:
        ``path`` as a ``Path``.

    Raises:
        MapFormatError: the 16x16 block around the start does not lie entirely inside the
            image and in free space, which the format requires.
    """
    path = Path(path)
    free = np.asarray(grid_map.free, dtype=bool)
    h, w = free.shape
    x, y = grid_map.start
    half = MARKER_SIZE // 2
    x0, y0 = x - half, y - half
    inside = x0 >= 0 and y0 >= 0 and x0 + MARKER_SIZE <= w and y0 + MARKER_SIZE <= h
    if not inside or not free[y0 : y0 + MARKER_SIZE, x0 : x0 + MARKER_SIZE].all():
        raise MapFormatError(
            f"{path}: cannot save map {grid_map.name!r}: the format needs a free "
            f"{MARKER_SIZE}x{MARKER_SIZE} px block around the start, pixels x {x0}..{x0 + MARKER_SIZE - 1}, "
            f"y {y0}..{y0 + MARKER_SIZE - 1}, but for start {grid_map.start} it "
            f"{'leaves the ' + str(w) + 'x' + str(h) + ' image' if not inside else 'overlaps obstacles'}; "
            "move the start deeper into free space"
        )
    rgba = np.empty((h, w, 4), dtype=np.uint8)
    rgba[..., :3] = np.where(free[..., None], np.array(FREE_COLOR, np.uint8), np.array(OBSTACLE_COLOR, np.uint8))
    rgba[..., 3] = 255
    rgba[y0 : y0 + MARKER_SIZE, x0 : x0 + MARKER_SIZE, :3] = START_COLOR
    iio.imwrite(path, rgba, extension=".png")
    logger.debug("saved map %s to %s", grid_map.name, path)
    return path
