"""A seeded random dungeon generator whose maps resemble the benchmark dungeon maps.

Maps are built on a grid of square tiles (16 px by default): rectangular rooms placed
without overlap, joined by corridors two tiles wide along a minimum spanning tree of the
room centres, plus a few extra corridors that close loops. The result is one connected
free region kept a fixed number of tiles away from the map edge, upscaled to pixels.

Maps of any size keep the statistics of the reference size (640 x 480 px): the interior
is split into a grid of sectors of about the reference interior each, and every sector
draws its own rooms and extra corridors as a reference map would (room count, room area
share, loops), so rooms, free space and loops per area stay those of the reference maps
however large the map is. One spanning tree over all rooms joins the sectors. A map of the
reference size is one sector.

``map_statistics`` measures the same properties on any free mask, so generated and
benchmark maps can be compared (see ``benchmarks/map_stats.py``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from grate.maps.grid_map import GridMap

__all__ = ["DungeonConfig", "generate_dungeon", "map_statistics"]

logger = logging.getLogger(__name__)

# Relative weight of tree-neighbour pairs when extra corridors are drawn (see _attempt).
_TREE_PAIR_WEIGHT = 0.1
# Number of nearest rooms of each room that extra corridors may join it to.
_EXTRA_NEIGHBOURS = 3
_FOUR_CONNECTED = ndimage.generate_binary_structure(2, 1)
_EIGHT_CONNECTED = ndimage.generate_binary_structure(2, 2)


@dataclass(frozen=True)
class DungeonConfig:
    """Parameters of ``generate_dungeon``; lengths are in tiles unless they say px.

    The defaults reproduce the statistics of the 200 benchmark maps at 640 x 480 px.

    Args:
        tile_size: tile side in px. Starts are tile centres, so ``save_map`` works for
            any tile size of at least 16 px (the marker block side).
        corridor_width: corridor width in tiles.
        border: width in tiles of the all-obstacle frame along every map edge.
        room_count: inclusive (min, max) number of rooms of a map of ``reference_tiles``;
            each sector scales both by its area relative to that map's interior.
        room_area: inclusive (min, max) share of the map area to fill with rooms, for a
            map of ``reference_tiles``; each sector draws a target uniformly from it
            (scaled like ``room_count``) and adds rooms until it is reached, within the
            room count. This keeps the free fraction as narrow as in the benchmark maps,
            where a fixed room count would spread it widely.
        room_side: inclusive (min, max) room side.
        room_side_step: room sides are ``room_side[0] + k * room_side_step``.
        room_side_decay: weight of the k-th room side is ``room_side_decay ** k``, so
            small rooms are the most common, as in the benchmark maps.
        room_gap: least number of obstacle tiles between two rooms.
        room_spread: each room goes to the one of this many random free positions that
            is farthest from the rooms already placed (1: the first free position).
        loop_probability: probability that a sector gets extra corridors beyond the
            spanning tree (each one usually closes a loop).
        extra_connections: inclusive (min, max) number of extra corridors when it does,
            for a map of ``reference_tiles`` (scaled by area like ``room_count``), between
            rooms of the sector.
        free_fraction: inclusive (min, max) fraction of free pixels; maps outside are
            resampled.
        reference_tiles: (width, height) in tiles of the map size the counts refer to;
            its interior (less the border) is the size of a sector.
        placement_tries: random positions tried per room before it is dropped.
        max_attempts: resampling limit; after it the map closest to ``free_fraction``
            is returned with a logged warning.
    """

    tile_size: int = 16
    corridor_width: int = 2
    border: int = 2
    room_count: tuple[int, int] = (1, 7)
    room_side: tuple[int, int] = (4, 14)
    room_side_step: int = 2
    room_side_decay: float = 0.45
    room_area: tuple[float, float] = (0.07, 0.11)
    room_gap: int = 1
    room_spread: int = 2
    loop_probability: float = 0.9
    extra_connections: tuple[int, int] = (3, 6)
    free_fraction: tuple[float, float] = (0.12, 0.34)
    reference_tiles: tuple[int, int] = (40, 30)
    placement_tries: int = 40
    max_attempts: int = 100

    def __post_init__(self) -> None:
        def check_range(name: str, lo: float, hi: float, least: float) -> None:
            if not least <= lo <= hi:
                raise ValueError(f"DungeonConfig.{name} must satisfy {least} <= min <= max, got ({lo}, {hi})")

        for name in ("tile_size", "corridor_width", "room_side_step", "room_spread", "placement_tries", "max_attempts"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"DungeonConfig.{name} must be at least 1, got {getattr(self, name)}")
        if self.border < 0 or self.room_gap < 0:
            raise ValueError(f"DungeonConfig.border and room_gap must be >= 0, got {self.border}, {self.room_gap}")
        check_range("room_count", *self.room_count, least=1)
        check_range("room_side", *self.room_side, least=self.corridor_width)
        check_range("extra_connections", *self.extra_connections, least=0)
        check_range("free_fraction", *self.free_fraction, least=0.0)
        check_range("room_area", *self.room_area, least=0.0)
        if self.free_fraction[1] > 1.0:
            raise ValueError(f"DungeonConfig.free_fraction max must be <= 1, got {self.free_fraction[1]}")
        if not 0.0 <= self.loop_probability <= 1.0:
            raise ValueError(f"DungeonConfig.loop_probability must lie in [0, 1], got {self.loop_probability}")
        if not self.room_side_decay > 0.0:
            raise ValueError(f"DungeonConfig.room_side_decay must be > 0, got {self.room_side_decay}")
        if min(self.reference_tiles) <= 2 * self.border:
            raise ValueError(f"DungeonConfig.reference_tiles {self.reference_tiles} leave no interior")


def _min_size_px(config: DungeonConfig) -> int:
    return (2 * config.border + config.room_side[0]) * config.tile_size


def _place_rooms(
    rng: np.random.Generator,
    counts: tuple[int, int],
    area: float,
    interior: tuple[int, int, int, int],
    config: DungeonConfig,
    placed: np.ndarray,
) -> np.ndarray:
    """Places non-overlapping rooms until their area reaches ``area`` tiles.

    Args:
        counts: inclusive (min, max) number of rooms; the minimum overrides ``area``.
        area: room area in tiles to reach.
        interior: (x_lo, y_lo, x_hi, y_hi) tile bounds, hi exclusive.
        placed: ``(m, 4)`` rooms (x, y, w, h) already on the map (of other sectors), kept
            ``room_gap`` apart from the new ones like the new ones from each other.

    Returns:
        ``(m + n, 4)`` int array: ``placed`` and then the new rooms,
        ``n <= counts[1]`` (rooms that find no place are dropped; ``n >= 1`` on an empty map).
    """
    x_lo, y_lo, x_hi, y_hi = interior
    sides = np.arange(config.room_side[0], config.room_side[1] + 1, config.room_side_step)
    weights = config.room_side_decay ** np.arange(len(sides), dtype=np.float64)
    fit_w, fit_h = sides <= x_hi - x_lo, sides <= y_hi - y_lo
    p_w = weights * fit_w / np.sum(weights * fit_w)
    p_h = weights * fit_h / np.sum(weights * fit_h)
    tries, gap = config.placement_tries, config.room_gap
    # Only rooms reaching into the sector grown by a room side and the gap can be in a new
    # room's way; spreading is judged against those too, so that the cost of a room does not
    # grow with the map.
    reach = config.room_side[1] + gap
    near = (
        (placed[:, 0] + placed[:, 2] + reach > x_lo)
        & (placed[:, 0] < x_hi + reach)
        & (placed[:, 1] + placed[:, 3] + reach > y_lo)
        & (placed[:, 1] < y_hi + reach)
    )
    rooms = placed[near]
    new_rooms = []
    placed_area = 0
    for k in range(counts[1]):
        if k >= counts[0] and placed_area >= area:
            break
        # One batch of candidates per room keeps the number of generator calls small.
        w = rng.choice(sides, size=tries, p=p_w)
        h = rng.choice(sides, size=tries, p=p_h)
        x = x_lo + np.floor(rng.random(tries) * (x_hi - x_lo - w + 1)).astype(np.int64)
        y = y_lo + np.floor(rng.random(tries) * (y_hi - y_lo - h + 1)).astype(np.int64)
        if len(rooms):
            rx, ry, rw, rh = (rooms[:, i][None, :] for i in range(4))
            apart = (
                (x[:, None] >= rx + rw + gap)
                | (rx >= x[:, None] + w[:, None] + gap)
                | (y[:, None] >= ry + rh + gap)
                | (ry >= y[:, None] + h[:, None] + gap)
            )
            ok = np.flatnonzero(apart.all(axis=1))[: config.room_spread]
            if len(ok) > 1:
                # Best of a few candidates: the one farthest from the placed rooms, so that
                # rooms spread over the map as in the benchmark maps instead of bunching.
                cx, cy = 2 * x[ok] + w[ok], 2 * y[ok] + h[ok]
                far = (np.abs(cx[:, None] - (2 * rx + rw)) + np.abs(cy[:, None] - (2 * ry + rh))).min(axis=1)
                ok = ok[[np.argmax(far)]]
        else:
            ok = np.arange(1)
        if len(ok):
            i = ok[0]
            room = [x[i], y[i], w[i], h[i]]
            rooms = np.vstack([rooms, [room]])
            new_rooms.append(room)
            placed_area += int(w[i] * h[i])
    return np.vstack([placed, np.array(new_rooms, dtype=np.int64).reshape(-1, 4)])


def _spanning_tree(centres: np.ndarray) -> list[tuple[int, int]]:
    """Prim's minimum spanning tree on Manhattan distances; returns the edges."""
    n = len(centres)
    dist = np.abs(centres[:, None, :] - centres[None, :, :]).sum(axis=2)
    in_tree = np.zeros(n, dtype=bool)
    in_tree[0] = True
    best = dist[0].astype(np.float64)
    parent = np.zeros(n, dtype=np.int64)
    edges = []
    for _ in range(n - 1):
        cand = np.where(in_tree, np.inf, best)
        j = int(np.argmin(cand))
        edges.append((int(parent[j]), j))
        in_tree[j] = True
        closer = dist[j] < best
        best = np.where(closer, dist[j], best)
        parent = np.where(closer, j, parent)
    return edges


def _carve_corridor(
    tiles: np.ndarray, rng: np.random.Generator, a: np.ndarray, b: np.ndarray, width: int
) -> None:
    """Carves a straight or L-shaped corridor of ``width`` tiles between rooms a and b.

    Both ends are ``width x width`` blocks inside the rooms and every piece is a band of
    such blocks, so the free region stays a union of ``width x width`` blocks.
    """
    ax_hi, ay_hi = a[0] + a[2] - width, a[1] + a[3] - width
    bx_hi, by_hi = b[0] + b[2] - width, b[1] + b[3] - width
    ox_lo, ox_hi = max(a[0], b[0]), min(ax_hi, bx_hi)
    oy_lo, oy_hi = max(a[1], b[1]), min(ay_hi, by_hi)
    r = rng.random(5)
    if ox_lo <= ox_hi:  # the rooms overlap in x: one vertical corridor suffices
        x = ox_lo + int(r[0] * (ox_hi - ox_lo + 1))
        y0, y1 = sorted((a[1] + int(r[1] * (ay_hi - a[1] + 1)), b[1] + int(r[2] * (by_hi - b[1] + 1))))
        tiles[y0 : y1 + width, x : x + width] = True
        return
    if oy_lo <= oy_hi:
        y = oy_lo + int(r[0] * (oy_hi - oy_lo + 1))
        x0, x1 = sorted((a[0] + int(r[1] * (ax_hi - a[0] + 1)), b[0] + int(r[2] * (bx_hi - b[0] + 1))))
        tiles[y : y + width, x0 : x1 + width] = True
        return
    ax, ay = a[0] + int(r[0] * (ax_hi - a[0] + 1)), a[1] + int(r[1] * (ay_hi - a[1] + 1))
    bx, by = b[0] + int(r[2] * (bx_hi - b[0] + 1)), b[1] + int(r[3] * (by_hi - b[1] + 1))
    if r[4] < 0.5:
        ax, ay, bx, by = bx, by, ax, ay
    # Horizontal leg from (ax, ay) to (bx, ay), then vertical leg to (bx, by).
    tiles[ay : ay + width, min(ax, bx) : max(ax, bx) + width] = True
    tiles[min(ay, by) : max(ay, by) + width, bx : bx + width] = True


def _scaled_range(lo: int, hi: int, scale: float, least: int) -> tuple[int, int]:
    lo_s = max(least, round(lo * scale))
    return lo_s, max(lo_s, math.ceil(hi * scale))


def _sectors(tiles_wh: tuple[int, int], config: DungeonConfig) -> list[tuple[int, int, int, int]]:
    """The interior split into a grid of sectors of about the reference interior each.

    Returns:
        Sector tile bounds (x_lo, y_lo, x_hi, y_hi), hi exclusive, in row-major order; one
        sector, the whole interior, for maps up to about the reference size.
    """
    tw, th = tiles_wh
    b = config.border
    ref_w, ref_h = (side - 2 * b for side in config.reference_tiles)
    nx, ny = max(1, round((tw - 2 * b) / ref_w)), max(1, round((th - 2 * b) / ref_h))
    xs = b + ((tw - 2 * b) * np.arange(nx + 1)) // nx
    ys = b + ((th - 2 * b) * np.arange(ny + 1)) // ny
    return [(int(xs[i]), int(ys[j]), int(xs[i + 1]), int(ys[j + 1])) for j in range(ny) for i in range(nx)]


def _extra_corridors(
    rng: np.random.Generator, centres: np.ndarray, in_tree: np.ndarray, scale: float, config: DungeonConfig
) -> list[tuple[int, int]]:
    """The extra corridors of one sector: pairs of indices into its rooms.

    Only near pairs (each room with its few nearest rooms) get extra corridors, whatever the
    map size, as a far one would cut across the map.

    Args:
        centres: ``(n, 2)`` doubled centres of the sector's rooms.
        in_tree: ``(n, n)`` bool, the pair is joined by the spanning tree.
        scale: the sector's area relative to the reference interior.
    """
    n = len(centres)
    if rng.random() >= config.loop_probability:
        return []
    e_lo, e_hi = _scaled_range(*config.extra_connections, scale, least=0)
    n_extra = int(rng.integers(e_lo, e_hi + 1))
    if not n_extra:
        return []
    dist = np.abs(centres[:, None, :] - centres[None, :, :]).sum(axis=2)
    near = np.zeros((n, n), dtype=bool)
    order = np.argsort(dist, axis=1, kind="stable")[:, 1 : _EXTRA_NEIGHBOURS + 1]
    near[np.repeat(np.arange(n), order.shape[1]), order.ravel()] = True
    near |= near.T
    iu, ju = np.nonzero(np.triu(near, k=1))
    # Pairs outside the tree close loops through other rooms; a second corridor
    # between tree neighbours often runs along the first and closes none.
    w = np.where(in_tree[iu, ju], _TREE_PAIR_WEIGHT, 1.0)
    picks = rng.choice(len(iu), size=n_extra, p=w / w.sum())
    return [(int(iu[k]), int(ju[k])) for k in picks]


def _attempt(
    rng: np.random.Generator, tiles_wh: tuple[int, int], config: DungeonConfig
) -> tuple[np.ndarray, np.ndarray]:
    """One dungeon on the tile grid.

    Returns:
        ``(th, tw)`` bool free tiles, and the ``(n, 4)`` rooms (x, y, w, h) in tiles.
    """
    tw, th = tiles_wh
    b, cw = config.border, config.corridor_width
    ref_w, ref_h = config.reference_tiles
    ref_interior = (ref_w - 2 * b) * (ref_h - 2 * b)
    tiles = np.zeros((th, tw), dtype=bool)
    sectors = _sectors(tiles_wh, config)
    rooms = np.empty((0, 4), dtype=np.int64)
    firsts, scales = [], []
    for x_lo, y_lo, x_hi, y_hi in sectors:
        scale = (x_hi - x_lo) * (y_hi - y_lo) / ref_interior
        counts = _scaled_range(*config.room_count, scale, least=1)
        lo, hi = config.room_area
        # A sector fills the share of the whole reference map that the reference map does.
        area = ref_w * ref_h * scale * (lo + rng.random() * (hi - lo))
        firsts.append(len(rooms))
        scales.append(scale)
        rooms = _place_rooms(rng, counts, area, (x_lo, y_lo, x_hi, y_hi), config, rooms)
    for x, y, w, h in rooms:
        tiles[y : y + h, x : x + w] = True
    n = len(rooms)
    if n < 2:
        return tiles, rooms
    centres = rooms[:, :2] * 2 + rooms[:, 2:]  # doubled centres stay integral
    edges = _spanning_tree(centres)
    in_tree = np.zeros((n, n), dtype=bool)
    for i, j in edges:
        in_tree[i, j] = in_tree[j, i] = True
    for first, last, scale in zip(firsts, firsts[1:] + [n], scales):
        if last - first >= 2:
            extra = _extra_corridors(rng, centres[first:last], in_tree[first:last, first:last], scale, config)
            edges += [(first + i, first + j) for i, j in extra]
    for i, j in edges:
        _carve_corridor(tiles, rng, rooms[i], rooms[j], cw)
    return tiles, rooms


def generate_dungeon(
    seed: int, width: int = 640, height: int = 480, config: DungeonConfig = DungeonConfig()
) -> GridMap:
    """Generates a random dungeon map; the same arguments always give the same map.

    The map is laid out on ``width // tile_size`` x ``height // tile_size`` tiles; pixels
    of a partial tile at the right or bottom edge are obstacle. Maps with more than one
    connected free region or with a free fraction outside ``config.free_fraction`` are
    resampled from the same random stream.

    Args:
        seed: non-negative seed of the ``numpy.random.Generator``.
        width: map width in px.
        height: map height in px.
        config: generator parameters.

    Returns:
        A ``GridMap`` with ``free`` of shape ``(height, width)``, named ``dungeon_{seed}``,
        whose start is the centre ``(x0 + 8, y0 + 8)`` of a room tile with top-left
        pixel ``(x0, y0)``, chosen with the seed.

    Raises:
        ValueError: the seed is negative or the map is too small for the border plus one
            room of the smallest side.
    """
    if int(seed) < 0:
        raise ValueError(f"generate_dungeon: seed must be a non-negative integer, got {seed}")
    ts, b = config.tile_size, config.border
    tw, th = int(width) // ts, int(height) // ts
    need = 2 * b + config.room_side[0]
    if tw < need or th < need:
        side = _min_size_px(config)
        raise ValueError(
            f"generate_dungeon: a {width}x{height} px map is too small; it needs at least "
            f"{side}x{side} px ({need} tiles of {ts} px each way: {b} border tiles on each side "
            f"and a room of at least {config.room_side[0]} tiles)"
        )
    rng = np.random.default_rng(int(seed))
    px_area = float(width) * float(height)
    lo, hi = config.free_fraction
    best, best_rooms, best_miss = None, None, math.inf
    for _ in range(config.max_attempts):
        tiles, rooms = _attempt(rng, (tw, th), config)
        _, components = ndimage.label(tiles, structure=_FOUR_CONNECTED)
        if components != 1:
            continue
        fraction = tiles.sum() * ts * ts / px_area
        miss = max(lo - fraction, fraction - hi, 0.0)
        if miss < best_miss:
            best, best_rooms, best_miss = tiles, rooms, miss
        if miss == 0.0:
            break
    if best is None:  # unreachable in practice: one room alone is always connected
        raise RuntimeError(f"generate_dungeon: no connected map for seed {seed} in {config.max_attempts} attempts")
    if best_miss > 0.0:
        logger.warning(
            "generate_dungeon(seed=%s, %sx%s): free fraction range %s not reached in %d attempts; "
            "returning the closest map",
            seed,
            width,
            height,
            config.free_fraction,
            config.max_attempts,
        )
    free = np.zeros((int(height), int(width)), dtype=bool)
    free[: th * ts, : tw * ts] = np.repeat(np.repeat(best, ts, axis=0), ts, axis=1)
    # Start in a room, as all benchmark maps do, not in a corridor.
    room_tiles = np.zeros_like(best)
    for x, y, w, h in best_rooms:
        room_tiles[y : y + h, x : x + w] = True
    ty, tx = np.nonzero(room_tiles)
    k = int(rng.integers(len(tx)))
    start = (int(tx[k]) * ts + ts // 2, int(ty[k]) * ts + ts // 2)
    return GridMap(free=free, start=start, name=f"dungeon_{int(seed)}")


def _box_opening(mask: np.ndarray, k: int) -> np.ndarray:
    """Morphological opening of a bool ``(H, W)`` mask by a ``k x k`` square.

    Pixels outside the mask count as obstacle, so free space at the edge is not widened.
    """
    # The grey-level filters are separable and far faster than binary_opening for large k.
    opened = ndimage.grey_opening(mask.astype(np.uint8), size=(k, k), mode="constant", cval=0)
    return opened.astype(bool)


def _coarse_grid(free: np.ndarray, g: int) -> np.ndarray | None:
    """The ``g x g`` px block grid of ``free`` if every block is all free or all obstacle.

    Blocks that stick out past the right or bottom edge must be obstacle.
    """
    if g <= 1:
        return None
    h, w = free.shape
    th, tw = -(-h // g), -(-w // g)
    padded = np.zeros((th * g, tw * g), dtype=bool)
    padded[:h, :w] = free
    blocks = padded.reshape(th, g, tw, g)
    coarse = blocks.any(axis=(1, 3))
    return coarse if np.array_equal(blocks.all(axis=(1, 3)), coarse) else None


def map_statistics(free: np.ndarray, tile_size: int = 16, corridor_width: int = 2, room_side: int = 4) -> dict:
    """Measures the structure of a free-space mask.

    Tile-aligned masks (the benchmark and generated maps) are measured on their tile grid,
    which gives the same values as on the pixels and is much faster.

    Args:
        free: ``(H, W)`` bool array, True where free.
        tile_size: tile side in px.
        corridor_width: corridor width in tiles; ``block_union`` tests this width.
        room_side: least room side in tiles; room-like areas are what survives an
            opening by a square of this side.

    Returns:
        A dict with ``free_fraction``; ``components`` (4-connected free regions);
        ``holes`` (obstacle regions, 8-connected, that do not touch the map edge: the
        number of independent loops of a connected free region); ``rooms`` (connected
        areas left by the opening by ``room_side`` tiles) and ``room_area_fraction`` (their
        share of the free area); ``border_px`` (least distance of a free pixel to the map
        edge); ``extent_px`` (width, height of the bounding box of free space);
        ``block_union`` (free space is a union of ``corridor_width``-tile squares, so
        no passage is narrower); ``min_width_px`` (largest square side ``k`` for which the
        free space is a union of ``k x k`` squares).
    """
    free = np.asarray(free, dtype=bool)
    h, w = free.shape
    ys, xs = np.nonzero(free)
    border = int(min(ys.min(), xs.min(), h - 1 - ys.max(), w - 1 - xs.max())) if len(ys) else 0
    extent = (int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)) if len(ys) else (0, 0)

    # Upscaling by whole tiles keeps connectivity, holes and openings by whole tiles, and
    # the largest fitting square of a tile-aligned region is a whole number of tiles.
    coarse = _coarse_grid(free, tile_size)
    grid, cell_px = (free, 1) if coarse is None else (coarse, tile_size)
    tile = tile_size // cell_px  # tile side in grid cells
    _, components = ndimage.label(grid, structure=_FOUR_CONNECTED)
    obstacle_labels, n_obstacle = ndimage.label(~grid, structure=_EIGHT_CONNECTED)
    edge = np.concatenate([obstacle_labels[0], obstacle_labels[-1], obstacle_labels[:, 0], obstacle_labels[:, -1]])
    holes = n_obstacle - len(np.setdiff1d(np.unique(edge), [0]))
    rooms_mask = _box_opening(grid, room_side * tile)
    _, rooms = ndimage.label(rooms_mask, structure=_FOUR_CONNECTED)
    # Binary search: a union of (k+1)-squares is also a union of k-squares.
    lo, hi = 0, min(grid.shape[0], grid.shape[1], 8 * tile)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if np.array_equal(_box_opening(grid, mid), grid):
            lo = mid
        else:
            hi = mid - 1
    return {
        "free_fraction": float(free.mean()),
        "components": int(components),
        "holes": int(holes),
        "rooms": int(rooms),
        "room_area_fraction": float(rooms_mask.sum() / max(1, grid.sum())),
        "border_px": border,
        "extent_px": extent,
        "block_union": bool(np.array_equal(_box_opening(grid, corridor_width * tile), grid)),
        "min_width_px": int(lo) * cell_px,
    }
