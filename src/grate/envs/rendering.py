"""Frames of an exploration episode, GIFs of whole episodes and a PNG of their end.

A frame is the map drawing (belief, frontier cells, graph edges, the travelled path, graph
nodes coloured by utility or as visited, the robot and, where known, the next waypoint) with a
panel on its right: the overlay text (map, step, travel distance, explored fraction, outcome)
above a legend of every colour. The panel never covers the map; the frame is as tall as the
taller of the two.

Frames are drawn as ``(h, w)`` uint8 indices into the fixed :data:`PALETTE`, so GIF frames need
no colour quantisation. :class:`FrameCanvas` keeps the belief drawing from one frame to the
next and redraws only the block that changed (the belief only changes within sensor range
of the robot); a map larger than ``max_side`` is drawn scaled down: each frame pixel shows the
maximum belief code of the map pixels it covers (occupied over free over unknown, so thin
walls stay unbroken) and the graph, path and markers are drawn at the scaled positions with
markers of a fixed size in frame pixels. :class:`EpisodeRecorder` uses one canvas for a whole
episode and writes the GIF and the full-resolution PNG of the last state.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Iterable
from pathlib import Path

import numba
import numpy as np

from grate.sim.belief import FREE, OCCUPIED, UNKNOWN
from grate.sim.exploration import Exploration

__all__ = ["PALETTE", "EpisodeRecorder", "FrameCanvas", "render_frame", "write_gif"]

# Palette indices. The belief codes double as indices, so the belief drawing needs no lookup.
_UNKNOWN, _FREE, _OCCUPIED = int(UNKNOWN), int(FREE), int(OCCUPIED)
_FRONTIER, _EDGE, _PATH, _ROBOT, _VISITED, _WAYPOINT, _PANEL, _INK, _DONE, _FAILED = range(3, 13)
_BASE_RGB = (
    (128, 128, 128),  # unknown
    (236, 236, 236),  # free
    (24, 24, 24),  # occupied
    (220, 40, 40),  # frontier
    (150, 185, 225),  # graph edge
    (255, 140, 0),  # path
    (200, 0, 120),  # robot
    (40, 160, 70),  # visited node
    (0, 200, 255),  # next waypoint
    (255, 255, 255),  # panel background, text on the outcome bands
    (0, 0, 0),  # text, swatch borders, the separator
    (30, 140, 60),  # band of a completed exploration
    (200, 30, 30),  # band of an unfinished one
)
_UTILITY_LEVELS = 16
_UTILITY0 = len(_BASE_RGB)  # index of utility level 0; the highest level is _UTILITY0 + 15
_UTILITY_LOW, _UTILITY_HIGH = np.array([40, 70, 200]), np.array([250, 210, 20])

PALETTE = np.concatenate(
    [
        np.array(_BASE_RGB, dtype=np.uint8),
        (_UTILITY_LOW + np.linspace(0.0, 1.0, _UTILITY_LEVELS)[:, None] * (_UTILITY_HIGH - _UTILITY_LOW)).astype(
            np.uint8
        ),
    ]
)
"""``(C, 3)`` uint8 RGB colour of each palette index of a frame."""

# Marker half-sizes in frame pixels, whatever the map's scale.
_NODE_RADIUS = 1
_ROBOT_RADIUS = 3
_WAYPOINT_RADIUS = 5
_WAYPOINT_THICKNESS = 2

# Panel layout, in panel pixels before the panel is scaled up for large frames. Pillow's
# default bitmap font has 6 x 11 pixel glyphs.
_PANEL_WIDTH = 208
_MARGIN = 6
_LINE = 13
_CHAR_WIDTH = 6
_SEPARATOR = 2
_SWATCH = (16, 10)  # width, height
_LEGEND = (
    ("free", "fill", _FREE),
    ("occupied", "fill", _OCCUPIED),
    ("unknown", "fill", _UNKNOWN),
    ("frontier", "fill", _FRONTIER),
    ("graph edge", "line", _EDGE),
    ("graph node: utility low-high", "gradient", _UTILITY0),
    ("visited node", "fill", _VISITED),
    ("path", "line", _PATH),
    ("robot", "fill", _ROBOT),
    ("next waypoint", "ring", _WAYPOINT),
)
_TEXT_LINES = 5  # map, step, distance in px, distance in m, explored
_BAND_LINES = 2  # the outcome band
_LEGEND_TOP = _MARGIN + (_TEXT_LINES + _BAND_LINES) * _LINE + _LINE
_PANEL_HEIGHT = _LEGEND_TOP + len(_LEGEND) * (_LINE + 1) + _MARGIN
# Frames at least this tall (map drawing) get their panel scaled up by whole multiples.
_PANEL_SCALE_HEIGHT = 450


@numba.njit(cache=True, nogil=True)
def _draw_segments(image, x0, y0, x1, y1, colour):
    """Draw the segments ``(x0[e], y0[e])`` → ``(x1[e], y1[e])`` (``(E,)`` int64 frame pixels)
    into ``image`` ``(h, w)`` uint8 in place: one pixel per step along the longer axis."""
    h, w = image.shape
    for e in range(x0.shape[0]):
        dx = x1[e] - x0[e]
        dy = y1[e] - y0[e]
        n = max(abs(dx), abs(dy))
        for s in range(n + 1):
            t = s / n if n > 0 else 0.0
            x = x0[e] + int(np.rint(t * dx))
            y = y0[e] + int(np.rint(t * dy))
            if 0 <= x < w and 0 <= y < h:
                image[y, x] = colour


@numba.njit(cache=True, nogil=True)
def _fill_rects(image, x0, y0, x1, y1, colours):
    """Fill the inclusive rectangles ``[x0, x1] x [y0, y1]`` (``(M,)`` int64 frame pixels,
    clipped to ``image`` ``(h, w)``) with ``colours`` ``(M,)`` uint8, in order."""
    h, w = image.shape
    for m in range(x0.shape[0]):
        for y in range(max(y0[m], 0), min(y1[m], h - 1) + 1):
            for x in range(max(x0[m], 0), min(x1[m], w - 1) + 1):
                image[y, x] = colours[m]


def _squares(image: np.ndarray, centres: np.ndarray, radius: int, colours: np.ndarray) -> None:
    """Fill ``(2r+1)``-pixel squares at ``centres`` ``(M, 2)`` (frame x, y) with ``colours`` ``(M,)``."""
    x, y = centres[:, 0].astype(np.int64), centres[:, 1].astype(np.int64)
    _fill_rects(image, x - radius, y - radius, x + radius, y + radius, colours.astype(np.uint8))


@functools.lru_cache(maxsize=1)
def _font():
    """Pillow's built-in bitmap font (glyphs of exact palette indices, no anti-aliasing)."""
    from PIL import ImageFont

    return ImageFont.load_default_imagefont()


def _legend_panel() -> np.ndarray:
    """The panel with its legend drawn and the text area blank: ``(ph, pw)`` uint8 indices."""
    from PIL import Image, ImageDraw

    panel = np.full((_PANEL_HEIGHT, _PANEL_WIDTH), _PANEL, dtype=np.uint8)
    sw, sh = _SWATCH
    for row, (_, kind, colour) in enumerate(_LEGEND):
        y = _LEGEND_TOP + row * (_LINE + 1)
        box = panel[y : y + sh, _MARGIN : _MARGIN + sw]
        box[:] = _INK
        inner = box[1:-1, 1:-1]
        if kind == "gradient":
            levels = np.arange(inner.shape[1]) * _UTILITY_LEVELS // inner.shape[1]
            inner[:] = (colour + levels)[None, :]
        elif kind == "line":
            inner[:] = _FREE
            inner[sh // 2 - 2 : sh // 2, :] = colour
        else:
            inner[:] = colour
            if kind == "ring":
                t = _WAYPOINT_THICKNESS
                inner[t:-t, t:-t] = _FREE
    image = Image.fromarray(panel)
    draw = ImageDraw.Draw(image)
    font = _font()
    for row, (label, _, _) in enumerate(_LEGEND):
        draw.text((_MARGIN + sw + 6, _LEGEND_TOP + row * (_LINE + 1) - 1), label, fill=_INK, font=font)
    return np.asarray(image).copy()


def _outcome(episode: Exploration, step_limit: int | None) -> tuple[list[str], int | None]:
    """The outcome lines and their band colour (None while the episode runs)."""
    if episode.complete:
        return ["explored: done"], _DONE
    if step_limit is not None and episode.steps >= step_limit:
        return ["NOT completed -", f"step limit ({step_limit}) reached"], _FAILED
    return ["exploring ..."], None


class FrameCanvas:
    """Palette-indexed frames of episodes on one map at one scale.

    Args:
        shape: the map's ``(H, W)``.
        max_side: the map drawing's longer side in frame pixels at most (maps are only ever
            scaled down); None: one frame pixel per map pixel.
        incremental: keep the belief drawing between frames and redraw only the block of
            frame pixels that covers the belief pixels changed since the previous frame
            (the same pixels as False, which redraws the whole belief every frame).

    Raises:
        ValueError: ``max_side`` is below 1.
    """

    def __init__(self, shape: tuple[int, int], max_side: int | None = None, *, incremental: bool = True):
        if max_side is not None and int(max_side) < 1:
            raise ValueError(f"max_side must be at least 1 pixel or None, got {max_side!r}")
        height, width = int(shape[0]), int(shape[1])
        scale = 1.0 if max_side is None else min(1.0, int(max_side) / max(height, width))
        h, w = max(1, round(height * scale)), max(1, round(width * scale))
        # Frame row i covers map rows row_edges[i] .. row_edges[i + 1] - 1 (likewise columns).
        self._row_edges = np.arange(h + 1) * height // h
        self._col_edges = np.arange(w + 1) * width // w
        self._row_of = np.repeat(np.arange(h), np.diff(self._row_edges))
        self._col_of = np.repeat(np.arange(w), np.diff(self._col_edges))
        self.shape = (height, width)
        self.map_shape = (h, w)
        self._identity = (h, w) == (height, width)
        self._layer = np.full((h, w), _UNKNOWN, dtype=np.uint8)
        self._shown = np.full((height, width), UNKNOWN, dtype=np.uint8) if incremental else None
        self._panel_scale = max(1, h // _PANEL_SCALE_HEIGHT)
        self._legend = _legend_panel()

    # -------------------------------------------------------------------------- belief
    def _pool(self, belief: np.ndarray, r0: int, r1: int, c0: int, c1: int) -> None:
        """Redraw frame rows ``r0 .. r1 - 1`` and columns ``c0 .. c1 - 1`` of the belief drawing."""
        y0, y1 = self._row_edges[r0], self._row_edges[r1]
        x0, x1 = self._col_edges[c0], self._col_edges[c1]
        block = belief[y0:y1, x0:x1]
        if not self._identity:
            block = np.maximum.reduceat(block, self._row_edges[r0:r1] - y0, axis=0)
            block = np.maximum.reduceat(block, self._col_edges[c0:c1] - x0, axis=1)
        self._layer[r0:r1, c0:c1] = block

    def _update_belief(self, belief: np.ndarray) -> None:
        if self._shown is None:
            self._pool(belief, 0, self.map_shape[0], 0, self.map_shape[1])
            return
        changed = belief != self._shown
        rows = np.flatnonzero(changed.any(axis=1))
        if len(rows) == 0:
            return
        y0, y1 = rows[0], rows[-1] + 1
        cols = np.flatnonzero(changed[y0:y1].any(axis=0))
        x0, x1 = cols[0], cols[-1] + 1
        self._pool(belief, self._row_of[y0], self._row_of[y1 - 1] + 1, self._col_of[x0], self._col_of[x1 - 1] + 1)
        self._shown[y0:y1, x0:x1] = belief[y0:y1, x0:x1]

    # ------------------------------------------------------------------------- drawing
    def _to_frame(self, points: np.ndarray) -> np.ndarray:
        """Map pixels ``(M, 2)`` (x, y) → the frame pixels ``(M, 2)`` int64 that show them."""
        points = np.asarray(points, dtype=np.int64).reshape(-1, 2)
        return np.stack([self._col_of[points[:, 0]], self._row_of[points[:, 1]]], axis=1)

    def _draw_frontiers(self, image: np.ndarray, mask: np.ndarray, cell: int) -> None:
        rows, cols = np.nonzero(mask)
        height, width = self.shape
        y0, x0 = rows * cell, cols * cell
        y1, x1 = np.minimum(y0 + cell, height) - 1, np.minimum(x0 + cell, width) - 1
        colours = np.full(len(rows), _FRONTIER, dtype=np.uint8)
        _fill_rects(image, self._col_of[x0], self._row_of[y0], self._col_of[x1], self._row_of[y1], colours)

    def mark_waypoint(self, frame: np.ndarray, point: tuple[int, int]) -> None:
        """Draw the next-waypoint ring around map pixel ``point`` (x, y) into ``frame`` (one of
        this canvas's frames) in place."""
        (x, y), = self._to_frame(np.asarray([point]))
        r, t = _WAYPOINT_RADIUS, _WAYPOINT_THICKNESS
        x0 = np.array([x - r, x - r, x - r, x + r - t + 1], dtype=np.int64)
        y0 = np.array([y - r, y + r - t + 1, y - r, y - r], dtype=np.int64)
        x1 = np.array([x + r, x + r, x - r + t - 1, x + r], dtype=np.int64)
        y1 = np.array([y - r + t - 1, y + r, y + r, y + r], dtype=np.int64)
        h, w = self.map_shape
        _fill_rects(frame[:h, :w], x0, y0, x1, y1, np.full(4, _WAYPOINT, dtype=np.uint8))

    def _panel(self, episode: Exploration, resolution: float | None, step_limit: int | None) -> np.ndarray:
        from PIL import Image, ImageDraw

        image = Image.fromarray(self._legend.copy())
        draw = ImageDraw.Draw(image)
        font = _font()
        chars = (_PANEL_WIDTH - 2 * _MARGIN) // _CHAR_WIDTH
        steps = f"step      {episode.steps}" + ("" if step_limit is None else f" / {step_limit}")
        lines = [
            f"map {episode.map.name}"[:chars],
            steps,
            f"distance  {episode.travel_distance:.0f} px",
            "" if resolution is None else f"          {episode.travel_distance * resolution:.1f} m",
            f"explored  {100.0 * episode.explored_fraction:.1f} %",
        ]
        for row, text in enumerate(lines):
            draw.text((_MARGIN, _MARGIN + row * _LINE), text, fill=_INK, font=font)
        outcome, band = _outcome(episode, step_limit)
        top = _MARGIN + _TEXT_LINES * _LINE + _LINE // 2
        ink = _INK
        if band is not None:
            bottom = top + len(outcome) * _LINE + 2
            draw.rectangle((_MARGIN - 3, top - 2, _PANEL_WIDTH - _MARGIN + 2, bottom), fill=band)
            ink = _PANEL
        for row, text in enumerate(outcome):
            draw.text((_MARGIN, top + row * _LINE), text[:chars], fill=ink, font=font)
        panel = np.asarray(image)
        k = self._panel_scale
        return panel.repeat(k, axis=0).repeat(k, axis=1) if k > 1 else panel

    def frame(
        self,
        episode: Exploration,
        *,
        next_waypoint: tuple[int, int] | None = None,
        resolution: float | None = None,
        step_limit: int | None = None,
    ) -> np.ndarray:
        """Draw the state of ``episode`` (on the canvas's map).

        Frontier cells are left out once exploration is complete (the coverage and explored
        done rules finish with a few left): the panel states the outcome instead.

        Args:
            episode: the episode.
            next_waypoint: the map pixel (x, y) the robot moves to next, marked with a ring.
            resolution: metres per map pixel for the distance line (None: the map's own
                resolution where it has one, else pixels only).
            step_limit: the episode's step cap, shown with the step count; an unfinished
                episode that has reached it is reported as stopped by the step limit.

        Returns:
            ``(max(h, ph), w + 2 + pw)`` uint8 indices into :data:`PALETTE`: the ``(h, w)``
            map drawing at the top left, the ``(ph, pw)`` panel on the right.
        """
        if episode.belief.shape != self.shape:
            raise ValueError(f"the canvas draws maps of shape {self.shape}, the episode's is {episode.belief.shape}")
        self._update_belief(episode.belief)
        if resolution is None:
            resolution = episode.map.resolution
        panel = self._panel(episode, resolution, step_limit)
        h, w = self.map_shape
        frame = np.full((max(h, panel.shape[0]), w + _SEPARATOR + panel.shape[1]), _PANEL, dtype=np.uint8)
        frame[:, w : w + _SEPARATOR] = _INK
        frame[h : h + _SEPARATOR, :w] = _INK  # where the panel is taller, the map's lower edge
        frame[: panel.shape[0], w + _SEPARATOR :] = panel
        image = frame[:h, :w]
        image[:] = self._layer
        graph = episode.graph
        nodes = self._to_frame(graph.positions)
        edges = graph.edges()
        _draw_segments(image, nodes[edges[:, 0], 0], nodes[edges[:, 0], 1], nodes[edges[:, 1], 0],
                       nodes[edges[:, 1], 1], _EDGE)
        if not episode.complete:
            self._draw_frontiers(image, episode.frontier_mask, episode.config.graph.frontier_cell)
        path = self._to_frame(np.asarray(episode.path))
        _draw_segments(image, path[:-1, 0], path[:-1, 1], path[1:, 0], path[1:, 1], _PATH)
        utility = graph.utility
        levels = np.rint((_UTILITY_LEVELS - 1) * utility / max(int(utility.max(initial=0)), 1)).astype(np.int64)
        colours = np.where(graph.visited, _VISITED, _UTILITY0 + levels)
        _squares(image, nodes, _NODE_RADIUS, colours)
        _squares(image, self._to_frame(np.asarray([episode.position])), _ROBOT_RADIUS, np.array([_ROBOT]))
        if next_waypoint is not None:
            self.mark_waypoint(frame, next_waypoint)
        return frame


def render_frame(
    episode: Exploration,
    *,
    next_waypoint: tuple[int, int] | None = None,
    resolution: float | None = None,
    step_limit: int | None = None,
    max_side: int | None = None,
) -> np.ndarray:
    """Draw the state of ``episode`` from scratch (see :meth:`FrameCanvas.frame`).

    Args:
        episode: the episode.
        next_waypoint: the map pixel (x, y) the robot moves to next, if known.
        resolution: metres per map pixel for the distance line (see :meth:`FrameCanvas.frame`).
        step_limit: the episode's step cap.
        max_side: the map drawing's longer side at most (None: one frame pixel per map pixel).

    Returns:
        ``(max(H, ph), W + 2 + pw)`` uint8 RGB image: the map drawing ``(H, W)`` (scaled down
        to ``max_side``) and the legend panel ``(ph, pw)`` on its right.
    """
    canvas = FrameCanvas(episode.belief.shape, max_side, incremental=False)
    return PALETTE[canvas.frame(episode, next_waypoint=next_waypoint, resolution=resolution, step_limit=step_limit)]


class EpisodeRecorder:
    """The frames of one episode for a GIF, and its last state at full resolution for a PNG.

    Call :meth:`capture` after the reset and after every step, and :meth:`finish` once the
    episode is over. A recorded frame marks the next waypoint: the node the robot stands on
    at the following capture.

    Args:
        max_side: GIF frames draw the map at most this many pixels on its longer side (maps
            are only scaled down; None: full resolution). The PNG is always full resolution.
        every: record the state after every ``every``-th step; the first and the last state
            are always recorded.
        resolution: metres per map pixel for the distance line (None: the map's own
            resolution where it has one, else pixels only).
        step_limit: the episode's step cap (see :meth:`FrameCanvas.frame`).

    Attributes:
        frames: the recorded frames, ``(h, w)`` uint8 indices into :data:`PALETTE`.
        final: after :meth:`finish`, the last state as a ``(H', W', 3)`` uint8 RGB frame with
            one pixel per map pixel.

    Raises:
        ValueError: ``every`` or ``max_side`` is below 1.
    """

    def __init__(
        self,
        max_side: int | None = 800,
        every: int = 1,
        resolution: float | None = None,
        step_limit: int | None = None,
    ):
        if int(every) < 1:
            raise ValueError(f"every must be a whole number of steps >= 1, got {every!r}")
        if max_side is not None and int(max_side) < 1:
            raise ValueError(f"max_side must be at least 1 pixel or None, got {max_side!r}")
        self.max_side = None if max_side is None else int(max_side)
        self.every = int(every)
        self.resolution = resolution
        self.step_limit = step_limit
        self.frames: list[np.ndarray] = []
        self.final: np.ndarray | None = None
        self._canvas: FrameCanvas | None = None
        self._last_step: int | None = None

    def _record(self, episode: Exploration) -> None:
        if self._canvas is None:
            self._canvas = FrameCanvas(episode.belief.shape, self.max_side)
        self.frames.append(
            self._canvas.frame(episode, resolution=self.resolution, step_limit=self.step_limit)
        )
        self._last_step = episode.steps

    def capture(self, episode: Exploration) -> None:
        """Note the state of ``episode``: mark it as the previous frame's next waypoint and
        record it if its step is due."""
        if self._last_step is not None and episode.steps == self._last_step + 1:
            self._canvas.mark_waypoint(self.frames[-1], episode.position)
        if episode.steps % self.every == 0:
            self._record(episode)

    def finish(self, episode: Exploration) -> None:
        """Record the last state of ``episode`` (if not yet) and draw it at full resolution."""
        if self._last_step != episode.steps:
            self._record(episode)
        self._last_step = None
        self.final = render_frame(episode, resolution=self.resolution, step_limit=self.step_limit)

    def write(self, gif_path: str | os.PathLike, fps: float = 5.0, hold_last_s: float = 2.0) -> tuple[Path, Path]:
        """Write the GIF to ``gif_path`` and the final frame as a PNG beside it (same stem).

        The palette frames go to Pillow as they are (no quantisation); the last frame stays
        on screen for ``hold_last_s`` seconds (at least one frame) so that the outcome can be read.

        Returns:
            The GIF and PNG paths.

        Raises:
            RuntimeError: nothing was recorded, or :meth:`finish` was not called.
        """
        import imageio.v3 as iio
        from PIL import Image

        if not self.frames or self.final is None:
            raise RuntimeError("EpisodeRecorder.write needs recorded frames and a finish() call")
        gif_path = Path(gif_path)
        gif_path.parent.mkdir(parents=True, exist_ok=True)
        palette = PALETTE.reshape(-1).tolist()
        images = []
        for frame in self.frames:
            image = Image.fromarray(frame)
            image.putpalette(palette)
            images.append(image)
        frame_ms = 1000.0 / fps
        durations = [frame_ms] * (len(images) - 1) + [max(frame_ms, 1000.0 * hold_last_s)]
        # optimize: Pillow makes the pixels that did not change since the previous frame
        # transparent, which compresses the mostly static frames a few times smaller.
        images[0].save(gif_path, save_all=True, append_images=images[1:], duration=durations, loop=0,
                       optimize=True)
        png_path = gif_path.with_suffix(".png")
        iio.imwrite(png_path, self.final)
        return gif_path, png_path


def write_gif(frames: Iterable[np.ndarray], path: str | os.PathLike, fps: float = 5.0) -> str:
    """Write RGB ``frames`` (``(H, W, 3)`` uint8 each) to an animated GIF at ``path`` (parent
    folders are created); imageio quantises their colours.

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
