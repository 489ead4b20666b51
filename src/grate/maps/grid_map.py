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

    Pixel ``(x, y)`` is ``free[y, x]``. Distances everywhere in grate are in pixels.
    """

    free: np.ndarray
    start: tuple[int, int]
    name: str = "map"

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

    def __repr__(self) -> str:
        return f"GridMap(name={self.name!r}, size={self.width}x{self.height}, start={self.start})"
