"""Collections of maps for training and evaluation: image folders and the generator."""

from __future__ import annotations

import abc
import itertools
import logging
import os
from collections import OrderedDict
from collections.abc import Iterator
from pathlib import Path

from grate.maps.dungeon import DungeonConfig, generate_dungeon
from grate.maps.grid_map import GridMap, MapFormatError
from grate.maps.io import load_map
from grate.maps.ros import STARTS_FILE_NAMES, is_map_yaml, read_starts

__all__ = ["FolderMapSet", "GeneratedMapSet", "ListMapSet", "MapSet", "make_map_set"]

logger = logging.getLogger(__name__)


class MapSet(abc.ABC):
    """A finite or endless indexed sequence of maps.

    Finite sets have a length and cycle: ``get(i)`` is map ``i % len(self)``, so any
    episode counter can index them. Endless sets (``is_finite`` False) raise
    ``TypeError`` from ``len()``, and iterating over them never stops.
    """

    @property
    @abc.abstractmethod
    def is_finite(self) -> bool:
        """Whether the set has a fixed number of maps."""

    @abc.abstractmethod
    def _size(self) -> int | None:
        """Number of maps, or None for an endless set."""

    @abc.abstractmethod
    def get(self, index: int) -> GridMap:
        """Returns map ``index`` (taken modulo the length for finite sets)."""

    def __len__(self) -> int:
        size = self._size()
        if size is None:
            raise TypeError(f"{type(self).__name__} is endless and has no length; check is_finite first")
        return size

    def __bool__(self) -> bool:
        # Without this, truth testing would fall back to __len__ and fail for endless sets.
        return True

    def __getitem__(self, index: int) -> GridMap:
        return self.get(index)

    def __iter__(self) -> Iterator[GridMap]:
        indices = range(len(self)) if self.is_finite else itertools.count()
        return (self.get(i) for i in indices)


class FolderMapSet(MapSet):
    """The maps of one folder, in sorted file-name order, loaded lazily.

    A folder of PNG maps (the benchmark format), or a folder of ROS ``map_server`` maps
    (``*.yaml`` beside their images), whose starts come from a sidecar file
    (:func:`~grate.maps.ros.read_starts`: ``starts.yaml`` in the folder, or ``starts``).
    Where a folder holds map YAMLs, those are the maps (any PNG there is taken as their
    image). Names sort as plain strings (``img_10.png`` before ``img_9.png``). Loaded maps
    are kept in a small LRU cache and shared between callers, so their ``free`` arrays are
    made read-only.

    Args:
        path: folder holding ``*.png`` or ``*.yaml`` map files (case-insensitive extension).
        count: use only the first ``count`` files in sorted order.
        cache_size: number of loaded maps kept in memory.
        starts: sidecar file of starts for map_server maps (default: ``starts.yaml`` or
            ``starts.yml`` in the folder).

    Raises:
        MapFormatError: the folder is missing or holds no maps, or its map_server maps have
            no starts file or a map has no entry in it.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        count: int | None = None,
        cache_size: int = 16,
        starts: str | os.PathLike | None = None,
    ) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise MapFormatError(f"{self.path}: map folder not found (or not a folder); check the path")
        sidecar = None if starts is None else Path(starts)
        skip = set(STARTS_FILE_NAMES)
        if sidecar is not None and sidecar.parent.resolve() == self.path.resolve():
            skip.add(sidecar.name)
        yamls = sorted(p for p in self.path.iterdir() if is_map_yaml(p) and p.is_file() and p.name not in skip)
        self.starts: dict[str, tuple[float, float]] | None = None
        if yamls:
            files = yamls
            if sidecar is None:
                sidecar = next((self.path / n for n in STARTS_FILE_NAMES if (self.path / n).is_file()), None)
            if sidecar is None:
                raise MapFormatError(
                    f"{self.path}: the folder holds map_server maps ({yamls[0].name}, ...) but no starts file; "
                    f"write {STARTS_FILE_NAMES[0]} mapping each map name to [x, y] in metres, or pass its path "
                    "(maps.starts=FILE)"
                )
            self.starts = read_starts(sidecar)
        else:
            files = sorted(p for p in self.path.iterdir() if p.suffix.lower() == ".png" and p.is_file())
        if not files:
            raise MapFormatError(f"{self.path}: the map folder holds no .png files (nor map_server .yaml maps)")
        if count is not None:
            if count < 1:
                raise ValueError(f"FolderMapSet: count must be at least 1, got {count}")
            if count > len(files):
                logger.warning("%s holds %d maps, fewer than count=%d; using all", self.path, len(files), count)
            files = files[:count]
        if self.starts is not None:
            missing = [p.stem for p in files if p.stem not in self.starts]
            if missing:
                raise MapFormatError(
                    f"{sidecar}: no start for map {missing[0]!r}"
                    f"{' (nor ' + ', '.join(map(repr, missing[1:])) + ')' if len(missing) > 1 else ''}; "
                    f"add a line `{missing[0]}: [x, y]` in metres in that map's frame"
                )
        self.files: list[Path] = files
        self._cache: OrderedDict[int, GridMap] = OrderedDict()
        self._cache_size = max(0, int(cache_size))

    @property
    def is_finite(self) -> bool:
        return True

    def _size(self) -> int:
        return len(self.files)

    def get(self, index: int) -> GridMap:
        i = int(index) % len(self.files)
        cached = self._cache.get(i)
        if cached is not None:
            self._cache.move_to_end(i)
            return cached
        path = self.files[i]
        grid_map = load_map(path, start=None if self.starts is None else self.starts[path.stem])
        grid_map.free.flags.writeable = False
        if self._cache_size:
            self._cache[i] = grid_map
            if len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        return grid_map

    def __repr__(self) -> str:
        return f"FolderMapSet({str(self.path)!r}, maps={len(self.files)})"


class ListMapSet(MapSet):
    """A fixed list of ready maps (e.g. one map loaded with a start given by the user).

    Args:
        maps: the maps, in order (at least one).
    """

    def __init__(self, maps: list[GridMap]) -> None:
        self.maps = list(maps)
        if not self.maps:
            raise ValueError("ListMapSet needs at least one map")

    @property
    def is_finite(self) -> bool:
        return True

    def _size(self) -> int:
        return len(self.maps)

    def get(self, index: int) -> GridMap:
        return self.maps[int(index) % len(self.maps)]

    def __repr__(self) -> str:
        return f"ListMapSet({[m.name for m in self.maps]})"


class GeneratedMapSet(MapSet):
    """Generated dungeon maps: map ``i`` is ``generate_dungeon(seed + i, width, height, config)``.

    Endless unless ``count`` is given; with ``count`` it cycles like a folder. Maps are
    generated on each ``get`` (a few ms), so each call returns fresh arrays.

    Args:
        seed: seed of map 0; must be non-negative.
        width: map width in px.
        height: map height in px.
        count: number of maps, or None for an endless set.
        config: generator parameters.
    """

    def __init__(
        self,
        seed: int = 0,
        width: int = 640,
        height: int = 480,
        count: int | None = None,
        config: DungeonConfig = DungeonConfig(),
    ) -> None:
        if int(seed) < 0:
            raise ValueError(f"GeneratedMapSet: seed must be non-negative, got {seed}")
        if count is not None and count < 1:
            raise ValueError(f"GeneratedMapSet: count must be at least 1 or None, got {count}")
        self.seed, self.width, self.height = int(seed), int(width), int(height)
        self.count = None if count is None else int(count)
        self.config = config
        # Fail at construction, not at the first episode, if the size is unusable.
        generate_dungeon(self.seed, self.width, self.height, self.config)

    @property
    def is_finite(self) -> bool:
        return self.count is not None

    def _size(self) -> int | None:
        return self.count

    def get(self, index: int) -> GridMap:
        index = int(index)
        if self.count is not None:
            index %= self.count
        elif index < 0:
            raise IndexError(f"GeneratedMapSet: an endless set has no negative index, got {index}")
        return generate_dungeon(self.seed + index, self.width, self.height, self.config)

    def __repr__(self) -> str:
        return (
            f"GeneratedMapSet(seed={self.seed}, size={self.width}x{self.height}, "
            f"count={'endless' if self.count is None else self.count})"
        )


def make_map_set(
    dir: str | os.PathLike | None = None,  # noqa: A002
    count: int | None = None,
    seed: int = 0,
    width: int = 640,
    height: int = 480,
    starts: str | os.PathLike | None = None,
) -> MapSet:
    """Returns the maps of folder ``dir`` if given, else generated maps.

    Args:
        dir: folder of PNG or map_server maps; ``seed``, ``width`` and ``height`` are then ignored.
        count: limit on the number of maps (None: the whole folder, or endless).
        seed: first generator seed.
        width: generated map width in px.
        height: generated map height in px.
        starts: sidecar file of starts for a folder of map_server maps (see :class:`FolderMapSet`).

    Returns:
        A ``FolderMapSet`` or a ``GeneratedMapSet``.
    """
    if dir is not None:
        return FolderMapSet(dir, count=count, starts=starts)
    return GeneratedMapSet(seed=seed, width=width, height=height, count=count)
