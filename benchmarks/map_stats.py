"""Compares the structure of benchmark maps with that of generated dungeon maps.

Prints one JSON object with summary statistics of both sets: free fraction, rooms,
loops (holes in the free region), extent of free space, border distance, corridor width,
connectivity and the generator's time per map. See ``grate.maps.map_statistics`` for the
definitions.

Usage:
    python benchmarks/map_stats.py --maps ../shared/maps/dungeon/test --count 200
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from grate.maps import FolderMapSet, GeneratedMapSet, map_statistics

# The benchmark maps sit beside the repository, not in it.
DEFAULT_MAPS = Path(__file__).resolve().parents[1] / ".." / "shared" / "maps" / "dungeon" / "test"


def summarise(rows: list[dict]) -> dict:
    """Reduces per-map statistics to distribution summaries."""
    rows = [{**r, "extent_width_px": r["extent_px"][0], "extent_height_px": r["extent_px"][1]} for r in rows]

    def spread(key: str) -> dict:
        v = np.array([r[key] for r in rows], dtype=np.float64)
        return {
            "min": float(v.min()),
            "p10": float(np.percentile(v, 10)),
            "median": float(np.median(v)),
            "mean": round(float(v.mean()), 4),
            "p90": float(np.percentile(v, 90)),
            "max": float(v.max()),
        }

    def histogram(key: str) -> dict:
        return {str(k): n for k, n in sorted(Counter(int(r[key]) for r in rows).items())}

    return {
        "maps": len(rows),
        "free_fraction": spread("free_fraction"),
        "rooms": {**spread("rooms"), "histogram": histogram("rooms")},
        "room_area_fraction": spread("room_area_fraction"),
        "holes": {**spread("holes"), "histogram": histogram("holes")},
        "fraction_with_loops": float(np.mean([r["holes"] > 0 for r in rows])),
        "fraction_connected": float(np.mean([r["components"] == 1 for r in rows])),
        "extent_width_px": spread("extent_width_px"),
        "extent_height_px": spread("extent_height_px"),
        "border_px_min": int(min(r["border_px"] for r in rows)),
        "fraction_block_union": float(np.mean([r["block_union"] for r in rows])),
        "min_width_px": histogram("min_width_px"),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", type=Path, default=DEFAULT_MAPS, help="benchmark map folder")
    parser.add_argument("--count", type=int, default=200, help="maps per set")
    parser.add_argument("--seed", type=int, default=0, help="first generator seed")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    args = parser.parse_args(argv)

    result: dict = {}
    if args.maps.is_dir():
        folder = FolderMapSet(args.maps, count=args.count)
        result["benchmark"] = {"folder": str(args.maps), **summarise([map_statistics(m.free) for m in folder])}
    else:
        result["benchmark"] = {"folder": str(args.maps), "error": "folder not found"}

    generated = GeneratedMapSet(seed=args.seed, width=args.width, height=args.height, count=args.count)
    t0 = time.perf_counter()
    maps = list(generated)
    per_map_ms = (time.perf_counter() - t0) * 1000.0 / max(1, len(maps))
    result["generated"] = {
        "seeds": [args.seed, args.seed + args.count - 1],
        "size": [args.width, args.height],
        "ms_per_map": round(per_map_ms, 3),
        **summarise([map_statistics(m.free) for m in maps]),
    }
    json.dump(result, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
