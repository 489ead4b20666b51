"""ROS ``map_server`` maps: a YAML file beside a PGM or PNG image.

:func:`read_map_yaml` reads such a map exactly as ``map_server`` (ROS 1) and
``nav2_map_server`` (ROS 2) publish it, into an :class:`~grate.maps.occupancy.OccupancyGrid`:

* YAML keys: ``image`` (path, relative to the YAML's folder), ``resolution`` (m/pixel, > 0),
  ``origin`` (``[x, y, yaw]``: the map-frame pose of the lower-left pixel), ``negate``
  (0/1), ``occupied_thresh`` and ``free_thresh`` (``0 ≤ free < occupied ≤ 1``) are required;
  ``mode`` (``trinary`` by default, ``scale`` or ``raw``) is optional. A non-zero yaw is
  refused (rotated maps are not supported).
* Each pixel's shade is the mean of its colour channels on 0..255 (in trinary mode the alpha
  channel, if any, is averaged in, as ``map_server`` does); its occupancy probability is
  ``p = (255 − v) / 255``, or ``v / 255`` with ``negate: 1``.
* ``trinary``: ``p > occupied_thresh`` → 100, ``p < free_thresh`` → 0, else −1.
  ``scale``: the same, except that a pixel not fully opaque is −1 and a ``p`` between the
  thresholds becomes ``round(100 · (p − free) / (occupied − free))``.
  ``raw``: the value is ``v`` itself when in 0..100, else −1.
* Image row 0 is the top of the map (the largest ``y``): the grid's rows are flipped, as
  ``map_server`` does.

Every malformed file raises :class:`~grate.maps.grid_map.MapFormatError` naming the file and
the field.

:func:`ground_truth` turns such a grid into the simulator's ground truth at the planner's
scale: see its docstring (conservative resampling, only the free space connected to the start,
a wall around the map).
"""

from __future__ import annotations

import math
import numbers
import os
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from grate.maps.grid_map import GridMap, MapFormatError
from grate.maps.occupancy import (
    PLANNER_RESOLUTION,
    RANK_FREE,
    RANK_OCCUPIED,
    OccupancyGrid,
    occupancy_ranks,
    resample_ranks,
)

__all__ = [
    "MAP_YAML_SUFFIXES",
    "STARTS_FILE_NAMES",
    "ground_truth",
    "is_map_yaml",
    "load_ros_map",
    "read_map_yaml",
    "read_starts",
]

MAP_YAML_SUFFIXES = (".yaml", ".yml")
STARTS_FILE_NAMES = ("starts.yaml", "starts.yml")
"""Names of the sidecar file of starts that a folder of map_server maps may hold."""
_REQUIRED = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")
_MODES = ("trinary", "scale", "raw")

#: Ground-truth grids are padded so that their sides are multiples of this many cells: the
#: frontier pooling block (4), so no pooled block straddles the map's edge.
_SIDE_MULTIPLE = 4


def is_map_yaml(path: str | os.PathLike) -> bool:
    """Whether ``path`` names a YAML file (by its suffix)."""
    return Path(path).suffix.lower() in MAP_YAML_SUFFIXES


def _number(path: Path, meta: dict, key: str) -> float:
    value = meta[key]
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(float(value)):
        raise MapFormatError(f"{path}: field {key!r} must be a finite number, got {value!r}")
    return float(value)


def _parse_yaml(path: Path) -> dict[str, Any]:
    import yaml

    if not path.exists():
        raise MapFormatError(f"{path}: map file not found; check the path and the working directory")
    if not path.is_file():
        raise MapFormatError(f"{path}: is not a file; pass the path of a map_server YAML file")
    try:
        meta = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        raise MapFormatError(f"{path}: is not valid YAML ({err})") from err
    if not isinstance(meta, dict):
        raise MapFormatError(
            f"{path}: a map_server YAML must be a mapping with the fields {', '.join(_REQUIRED)}; got {type(meta).__name__}"
        )
    missing = [key for key in _REQUIRED if key not in meta]
    if missing:
        raise MapFormatError(
            f"{path}: missing field {missing[0]!r}"
            f"{' (and ' + ', '.join(map(repr, missing[1:])) + ')' if len(missing) > 1 else ''}; "
            f"a map_server YAML needs {', '.join(_REQUIRED)}"
        )
    return meta


def _parse_fields(path: Path, meta: dict[str, Any]) -> dict[str, Any]:
    image = meta["image"]
    if not isinstance(image, str) or not image:
        raise MapFormatError(f"{path}: field 'image' must be a file name (a string), got {image!r}")
    resolution = _number(path, meta, "resolution")
    if resolution <= 0:
        raise MapFormatError(f"{path}: field 'resolution' must be > 0 (metres per pixel), got {meta['resolution']!r}")
    origin = meta["origin"]
    if (
        not isinstance(origin, (list, tuple))
        or len(origin) != 3
        or not all(isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(float(v)) for v in origin)
    ):
        raise MapFormatError(f"{path}: field 'origin' must be a list of three numbers [x, y, yaw], got {origin!r}")
    if abs(float(origin[2])) > 1e-9:
        raise MapFormatError(
            f"{path}: field 'origin' has yaw {origin[2]!r}; rotated maps are not supported, "
            "rotate the image and give yaw 0"
        )
    negate = meta["negate"]
    if isinstance(negate, bool):
        negate = int(negate)
    if not isinstance(negate, numbers.Integral) or negate not in (0, 1):
        raise MapFormatError(f"{path}: field 'negate' must be 0 or 1, got {meta['negate']!r}")
    occupied = _number(path, meta, "occupied_thresh")
    free = _number(path, meta, "free_thresh")
    if not 0.0 <= free < occupied <= 1.0:
        raise MapFormatError(
            f"{path}: thresholds out of order: need 0 <= free_thresh < occupied_thresh <= 1, "
            f"got free_thresh={meta['free_thresh']!r}, occupied_thresh={meta['occupied_thresh']!r}"
        )
    mode = meta.get("mode", "trinary")
    if mode not in _MODES:
        raise MapFormatError(f"{path}: field 'mode' must be one of {', '.join(_MODES)}, got {mode!r}")
    image_path = Path(image) if Path(image).is_absolute() else path.parent / image
    return {
        "image": image_path,
        "resolution": resolution,
        "origin": (float(origin[0]), float(origin[1])),
        "negate": bool(negate),
        "occupied": occupied,
        "free": free,
        "mode": mode,
    }


def _read_image(path: Path, image: Path) -> np.ndarray:
    """The image as float channels on 0..255, shape ``(H, W, C)``."""
    import imageio.v3 as iio

    if not image.is_file():
        raise MapFormatError(f"{path}: field 'image' names {image}, which does not exist (it is read relative to the YAML's folder)")
    try:
        pixels = np.asarray(iio.imread(image, index=0))
    except Exception as err:  # imageio raises OSError, ValueError, SyntaxError, ... by backend
        raise MapFormatError(f"{path}: field 'image': {image} cannot be read as an image ({type(err).__name__}: {err})") from err
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    if pixels.ndim != 3 or pixels.shape[2] not in (1, 2, 3, 4) or pixels.shape[0] == 0 or pixels.shape[1] == 0:
        raise MapFormatError(f"{path}: field 'image': {image} has an unsupported layout, array shape {pixels.shape}")
    if pixels.dtype == bool:
        return pixels.astype(np.float64) * 255.0
    if not np.issubdtype(pixels.dtype, np.integer):
        raise MapFormatError(f"{path}: field 'image': {image} has {pixels.dtype} pixels; use an 8- or 16-bit image")
    return pixels.astype(np.float64) * (255.0 / np.iinfo(pixels.dtype).max)


def read_map_yaml(path: str | os.PathLike) -> OccupancyGrid:
    """Read a ``map_server`` map (YAML + image) as ``map_server`` publishes it.

    Args:
        path: the YAML file.

    Returns:
        An :class:`~grate.maps.occupancy.OccupancyGrid` (row 0 at the origin) named after the
        YAML's stem.

    Raises:
        MapFormatError: missing field, wrong type, missing or unreadable image, thresholds out
            of order, zero resolution, unsupported yaw or mode; the message names the file and
            the field.

    Examples:
        >>> grid = read_map_yaml("depot.yaml")  # doctest: +SKIP
        >>> grid.resolution, grid.origin  # doctest: +SKIP
        (0.05, (0.0, 0.0))
    """
    path = Path(path)
    fields = _parse_fields(path, _parse_yaml(path))
    channels = _read_image(path, fields["image"])
    n = channels.shape[2]
    has_alpha = n in (2, 4)
    colour = channels[:, :, : n - 1] if has_alpha else channels
    alpha = channels[:, :, n - 1] if has_alpha else None
    mode = fields["mode"]
    if mode == "trinary" and has_alpha:
        shade = channels.mean(axis=2)  # map_server averages alpha in, in trinary mode
    else:
        shade = colour.mean(axis=2)
    p = shade / 255.0 if fields["negate"] else (255.0 - shade) / 255.0
    occupied, free = fields["occupied"], fields["free"]
    if mode == "raw":
        value = np.rint(shade)
        data = np.where((value >= 0) & (value <= 100), value, -1)
    else:
        data = np.full(p.shape, -1, dtype=np.int64)
        if mode == "scale":
            between = np.rint((p - free) / (occupied - free) * 100.0)
            data = np.where((p >= free) & (p <= occupied), between, data)
        data = np.where(p > occupied, 100, np.where(p < free, 0, data))
        if mode == "scale" and alpha is not None:
            data = np.where(alpha < 255.0, -1, data)
    grid = np.ascontiguousarray(data.astype(np.int8)[::-1])
    return OccupancyGrid(grid, fields["resolution"], fields["origin"], name=path.stem)


def _start_cell(path: Path, grid: OccupancyGrid, start: Any) -> tuple[int, int]:
    try:
        x, y = (float(v) for v in start)
    except (TypeError, ValueError) as err:
        raise MapFormatError(f"{path}: start must be a pair of numbers (x, y) in metres, got {start!r}") from err
    if not (math.isfinite(x) and math.isfinite(y)):
        raise MapFormatError(f"{path}: start must be finite, got {start!r}")
    row, col = grid.cell(x, y)
    w, h = grid.size_m
    ox, oy = grid.origin
    if not (0 <= row < grid.height and 0 <= col < grid.width):
        raise MapFormatError(
            f"{path}: start ({x:g}, {y:g}) m lies outside the map, which spans x {ox:g}..{ox + w:g} m "
            f"and y {oy:g}..{oy + h:g} m"
        )
    value = int(grid.data[row, col])
    if value == -1:
        raise MapFormatError(f"{path}: start ({x:g}, {y:g}) m is in unknown space; choose a point in free space")
    if value != 0:
        raise MapFormatError(f"{path}: start ({x:g}, {y:g}) m is in a wall (occupancy {value}); choose a point in free space")
    return row, col


def ground_truth(
    grid: OccupancyGrid,
    start: tuple[float, float],
    resolution: float = PLANNER_RESOLUTION,
    *,
    path: str | os.PathLike | None = None,
) -> GridMap:
    """The simulator's ground truth for an occupancy grid, at the planner's scale.

    * The grid is resampled to ``resolution`` (cells aligned with its origin) conservatively:
      a cell is free only if all of it is free (:func:`~grate.maps.occupancy.resample_ranks`).
    * Only free cells are traversable; unknown and occupied cells, and everything outside the
      map, are walls. A wall of at least one cell is added around the map, and the sides are
      padded to multiples of 4 cells, so the map's edge is sensed as a wall.
    * Free cells not connected (4-neighbourhood) to the start are walls too: the robot can
      neither reach nor see them, so they do not count towards coverage.

    Args:
        grid: the map, e.g. from :func:`read_map_yaml`.
        start: the robot start ``(x, y)`` in metres in the map frame.
        resolution: metres per cell of the result.
        path: the file named in error messages (default: the grid's name).

    Returns:
        A :class:`~grate.maps.grid_map.GridMap` in image orientation (row 0 at the top) with
        ``resolution`` and ``origin`` (the lower-left corner of its bottom-left cell, metres).

    Raises:
        MapFormatError: the start lies outside the map, in a wall or in unknown space, or in a
            cell that the resampling made non-free (within one cell of a wall or unknown).
    """
    where = Path(path) if path is not None else Path(grid.name)
    _start_cell(where, grid, start)
    ranks = occupancy_ranks(grid.data, free_max=0, occupied_min=1)  # map_server values: 0 free, else not
    # Target cells aligned with the grid's origin, then one wall cell around, padded to a multiple of 4.
    inner_w = math.ceil(grid.width * grid.resolution / resolution - 1e-6)
    inner_h = math.ceil(grid.height * grid.resolution / resolution - 1e-6)
    width = -(-(inner_w + 2) // _SIDE_MULTIPLE) * _SIDE_MULTIPLE
    height = -(-(inner_h + 2) // _SIDE_MULTIPLE) * _SIDE_MULTIPLE
    origin = (grid.origin[0] - resolution, grid.origin[1] - (height - inner_h - 1) * resolution)
    resampled = resample_ranks(
        ranks, grid.resolution, grid.origin, resolution, origin, (height, width), outside=RANK_OCCUPIED
    )
    free = (resampled == RANK_FREE)[::-1]  # image orientation
    col = math.floor((start[0] - origin[0]) / resolution + 1e-6)
    row = height - 1 - math.floor((start[1] - origin[1]) / resolution + 1e-6)
    if not free[row, col]:
        raise MapFormatError(
            f"{where}: start ({start[0]:g}, {start[1]:g}) m is free in the map but not at the planner's "
            f"{resolution:g} m scale (a cell is free only if all of it is); move it at least "
            f"{resolution:g} m away from walls and unknown space"
        )
    labels, _ = ndimage.label(free)
    free = labels == labels[row, col]
    return GridMap(free=free, start=(col, row), name=grid.name, resolution=resolution, origin=origin)


def load_ros_map(path: str | os.PathLike, start: Any, resolution: float = PLANNER_RESOLUTION) -> GridMap:
    """:func:`read_map_yaml` then :func:`ground_truth`: a map_server map as the simulator's
    ground truth, with the robot starting at ``start`` ``(x, y)`` metres in the map frame.

    Raises:
        MapFormatError: a malformed file, or a start that is missing, outside the map, in a
            wall or in unknown space.
    """
    path = Path(path)
    if start is None:
        raise MapFormatError(
            f"{path}: a map_server map has no start marker; give the start pose in metres in the "
            "map frame (load_map(path, start=(x, y)), or start=[x,y] for the apps)"
        )
    grid = read_map_yaml(path)
    try:
        start_xy = tuple(float(v) for v in start)
    except (TypeError, ValueError) as err:
        raise MapFormatError(f"{path}: start must be a pair of numbers (x, y) in metres, got {start!r}") from err
    if len(start_xy) != 2:
        raise MapFormatError(f"{path}: start must be a pair of numbers (x, y) in metres, got {start!r}")
    return ground_truth(grid, start_xy, resolution, path=path)


def read_starts(path: str | os.PathLike) -> dict[str, tuple[float, float]]:
    """Read a sidecar file of start poses: a YAML mapping from map name (the YAML file's
    stem) to ``[x, y]`` in metres in that map's frame, e.g.::

        depot: [3.0, 7.5]
        warehouse: [0.0, 0.0]

    Raises:
        MapFormatError: the file is missing, not a mapping, or an entry is not two numbers;
            the message names the file and the map.
    """
    import yaml

    path = Path(path)
    if not path.is_file():
        raise MapFormatError(f"{path}: starts file not found; write one mapping each map name to [x, y] in metres")
    try:
        entries = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        raise MapFormatError(f"{path}: starts file is not valid YAML ({err})") from err
    if not isinstance(entries, dict):
        raise MapFormatError(f"{path}: a starts file maps each map name to [x, y] in metres; got {type(entries).__name__}")
    starts = {}
    for name, value in entries.items():
        ok = (
            isinstance(value, (list, tuple))
            and len(value) == 2
            and all(isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(float(v)) for v in value)
        )
        if not ok:
            raise MapFormatError(f"{path}: the start of map {name!r} must be [x, y] in metres, got {value!r}")
        starts[str(name)] = (float(value[0]), float(value[1]))
    return starts
