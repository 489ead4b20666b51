"""The map object shared by the generator, the PNG loader and the simulator."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class MapFormatError(ValueError):
    """A map file or array that cannot be used; the message names the file and the problem."""


@dataclass(frozen=True, eq=False)
class GridMap:
    """A ground-truth occupancy map.

    Args:
        free: ``(H, W)`` bool array, True where the ground truth is free space.
        start: robot start ``(x, y)`` in pixels (column, row); must be a free pixel.
        name: a label for logs and tables (the file stem for loaded maps).
        resolution: metres per pixel, where the map has a metric frame (map_server maps,
            resampled to the planner's 0.1 m); None for the PNG and generated maps, whose
            scale is the kinematic model's ``resolution_m_per_px``.
        origin: ``(x, y)`` in metres of the lower-left corner of the bottom-left pixel
            (``free[H - 1, 0]``), where the map has a metric frame.

    Pixel ``(x, y)`` is ``free[y, x]``, row 0 at the top. Distances everywhere in grate are in
    pixels; :meth:`to_metres` and :meth:`to_pixel` convert for maps with a metric frame.
    """

    free: np.ndarray
    start: tuple[int, int]
    name: str = "map"
    resolution: float | None = None
    origin: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        free = np.ascontiguousarray(self.free, dtype=bool)
        if free.ndim != 2:
            raise MapFormatError(f"map {self.name!r}: expected a 2D array, got shape {free.shape}")
        object.__setattr__(self, "free", free)
        x, y = (int(v) for v in self.start)
        object.__setattr__(self, "start", (x, y))
        if not free.any():
            raise MapFormatError(f"map {self.name!r}: has no free space")
        h, w = free.shape
        if not (0 <= x < w and 0 <= y < h):
            raise MapFormatError(f"map {self.name!r}: start {self.start} lies outside the {w}x{h} map")
        if not free[y, x]:
            raise MapFormatError(f"map {self.name!r}: start {self.start} is not a free pixel")

    @property
    def height(self) -> int:
        return self.free.shape[0]

    @property
    def width(self) -> int:
        return self.free.shape[1]

    @property
    def free_fraction(self) -> float:
        return float(self.free.mean())

    @property
    def is_metric(self) -> bool:
        """Whether the map has a metric frame (``resolution`` and ``origin``)."""
        return self.resolution is not None and self.origin is not None

    def to_metres(self, x: float, y: float) -> tuple[float, float]:
        """Map-frame metres of the centre of pixel ``(x, y)`` (image orientation).

        Raises:
            ValueError: the map has no metric frame.
        """
        ox, oy, res = self._frame()
        return ox + (x + 0.5) * res, oy + (self.height - y - 0.5) * res

    def to_pixel(self, x: float, y: float) -> tuple[int, int]:
        """The pixel ``(x, y)`` holding map-frame point ``(x, y)`` metres (may lie outside).

        Raises:
            ValueError: the map has no metric frame.
        """
        ox, oy, res = self._frame()
        col = int(np.floor((x - ox) / res + 1e-6))
        row = self.height - 1 - int(np.floor((y - oy) / res + 1e-6))
        return col, row

    def _frame(self) -> tuple[float, float, float]:
        if not self.is_metric:
            raise ValueError(f"map {self.name!r} has no metric frame (no resolution and origin)")
        return float(self.origin[0]), float(self.origin[1]), float(self.resolution)

    def __repr__(self) -> str:
        metric = f", resolution={self.resolution}, origin={self.origin}" if self.is_metric else ""
        return f"GridMap(name={self.name!r}, size={self.width}x{self.height}, start={self.start}{metric})"
