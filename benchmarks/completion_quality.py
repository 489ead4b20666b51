"""How right a map-completion network is: precision and recall of its imagined free pixels.

The utility planner explores each map; in a random share of the states it passes through,
the network's completion (:func:`grate.planners.lookahead.predicted_map`, unlimited reach)
is compared with the ground truth on the unknown pixels, in bands of distance from the
known region. Prints one JSON line. Example::

    python benchmarks/completion_quality.py --maps ../shared/maps/dungeon/train --first 900 --count 20

``precision``: the share of pixels imagined free that are free; ``recall``: the share of the
free unknown pixels that are imagined free.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from scipy.ndimage import distance_transform_edt

from grate.maps import make_map_set
from grate.modules.map_completion import load_map_completion
from grate.planners.classical import DEFAULT_UTILITY_DECAY
from grate.planners.episode import slot_scores, utility_slot_costs
from grate.planners.lookahead import predicted_map
from grate.sim import Exploration, SimConfig

BANDS = ((0, 20), (20, 40), (40, 80), (80, 160))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--completion", default=None, help="map-completion file (default: the shipped one)")
    parser.add_argument("--maps", default=None, help="folder of maps (default: generated maps)")
    parser.add_argument("--first", type=int, default=0, help="index of the first map")
    parser.add_argument("--count", type=int, default=20, help="number of maps")
    parser.add_argument("--keep", type=float, default=0.2, help="share of the states compared")
    parser.add_argument("--threshold", type=float, default=0.5, help="free probability of an imagined free block")
    args = parser.parse_args()
    if args.completion is None:
        from grate.policies import shipped_completion

        args.completion = shipped_completion()
    net, _ = load_map_completion(args.completion)
    maps = make_map_set(args.maps, count=args.first + args.count)
    rng = np.random.default_rng(0)
    counts = np.zeros((len(BANDS), 3))  # imagined free ∧ free, imagined free, free
    states = 0
    for index in range(args.first, args.first + args.count):
        episode = Exploration(maps.get(index), SimConfig(done_rule="coverage"))
        while not episode.complete and episode.steps < 128:
            if rng.random() < args.keep:
                states += 1
                belief, truth = episode.belief, episode.map.free
                imagined = predicted_map(net, belief, np.inf, args.threshold)
                distance = distance_transform_edt(belief == 0)
                for b, (low, high) in enumerate(BANDS):
                    band = (belief == 0) & (distance > low) & (distance <= high)
                    counts[b] += [(imagined & truth & band).sum(), (imagined & band).sum(), (truth & band).sum()]
            episode.step(slot_scores(episode.valid_slots(), utility_slot_costs(episode, DEFAULT_UTILITY_DECAY)).slot)
    result = {"completion": str(args.completion), "maps": args.maps or "generated", "first": args.first,
              "count": args.count, "states": states, "threshold": args.threshold, "bands_px": {}}
    for (low, high), (hit, imagined, free) in zip(BANDS, counts):
        result["bands_px"][f"{low}-{high}"] = {"precision": round(hit / max(imagined, 1), 3),
                                               "recall": round(hit / max(free, 1), 3)}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
