"""RGB frames of an exploration episode and GIF writing."""

from __future__ import annotations

import os
from collections.abc import Iterable

import numpy as np

from grate.sim.belief import FREE, OCCUPIED
from grate.sim.exploration import Exploration

_UNKNOWN_RGB = (96, 96, 96)
_FREE_RGB = (236, 236, 236)
_OCCUPIED_RGB = (24, 24, 24)
_FRONTIER_RGB = (220, 40, 40)
_EDGE_RGB = (150, 185, 225)
_PATH_RGB = (255, 140, 0)
_ROBOT_RGB = (200, 0, 120)
_VISITED_RGB = (40, 160, 70)


def _draw_segments(image: np.ndarray, starts: np.ndarray, ends: np.ndarray, color: tuple[int, int, int]) -> None:
    """Draw segments ``(E, 2)`` → ``(E, 2)`` (pixel x, y) into ``image`` ``(H, W, 3)`` in place."""
    if len(starts) == 0:
        return
    starts = starts.astype(np.float64)
    ends = ends.astype(np.float64)
    length = int(np.ceil(np.abs(ends - starts).max())) + 1
    t = np.linspace(0.0, 1.0, max(length, 2))[None, :, None]
    points = np.rint(starts[:, None, :] + t * (ends - starts)[:, None, :]).astype(np.int64).reshape(-1, 2)
    h, w = image.shape[:2]
    inside = (points[:, 0] >= 0) & (points[:, 0] < w) & (points[:, 1] >= 0) & (points[:, 1] < h)
    points = points[inside]
    image[points[:, 1], points[:, 0]] = color


def _draw_squares(image: np.ndarray, centres: np.ndarray, radius: int, colors: np.ndarray) -> None:
    """Fill ``(2r+1)``-pixel squares at ``centres`` ``(M, 2)`` with ``colors`` ``(M, 3)``."""
    h, w = image.shape[:2]
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            x = np.clip(centres[:, 0] + dx, 0, w - 1)
            y = np.clip(centres[:, 1] + dy, 0, h - 1)
            image[y, x] = colors


def _utility_colors(utility: np.ndarray) -> np.ndarray:
    """Blue (zero utility) to yellow (the episode's highest) ``(M, 3)`` uint8."""
    scale = max(int(utility.max(initial=0)), 1)
    t = (utility / scale)[:, None]
    low, high = np.array([40, 70, 200]), np.array([250, 210, 20])
    return (low + t * (high - low)).astype(np.uint8)


def render_frame(episode: Exploration) -> np.ndarray:
    """Draw the belief, frontiers, graph (nodes coloured by utility), path and robot.

    Returns:
        ``(H, W, 3)`` uint8 RGB image at the map's resolution.
    """
    belief = episode.belief
    image = np.empty(belief.shape + (3,), dtype=np.uint8)
    image[:] = _UNKNOWN_RGB
    image[belief == FREE] = _FREE_RGB
    image[belief == OCCUPIED] = _OCCUPIED_RGB
    graph = episode.graph
    edges = graph.edges()
    _draw_segments(image, graph.positions[edges[:, 0]], graph.positions[edges[:, 1]], _EDGE_RGB)
    cell = episode.config.graph.frontier_cell
    rows, cols = np.nonzero(episode.frontier_mask)
    for dy in range(cell):
        for dx in range(cell):
            y, x = rows * cell + dy, cols * cell + dx
            inside = (y < image.shape[0]) & (x < image.shape[1])
            image[y[inside], x[inside]] = _FRONTIER_RGB
    path = np.asarray(episode.path)
    _draw_segments(image, path[:-1], path[1:], _PATH_RGB)
    colors = _utility_colors(graph.utility)
    colors[graph.visited] = _VISITED_RGB
    _draw_squares(image, graph.positions, 1, colors)
    _draw_squares(image, np.asarray([episode.position]), 3, np.asarray([_ROBOT_RGB], dtype=np.uint8))
    return image


def write_gif(frames: Iterable[np.ndarray], path: str | os.PathLike, fps: float = 5.0) -> str:
    """Write RGB ``frames`` to an animated GIF at ``path`` (parent folders are created).

    Returns:
        The path written.
    """
    import imageio.v3 as iio

    frames = list(frames)
    if not frames:
        raise ValueError("write_gif needs at least one frame")
    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    iio.imwrite(path, np.stack(frames), extension=".gif", duration=1000.0 / fps, loop=0)
    return path
