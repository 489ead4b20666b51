"""Soak test of the exploration env: many episodes, invariant checks, resident memory.

Runs ``--episodes`` episodes, in turn over a set of variants: the random and utility planners,
generated maps and (where the folder exists) the benchmark maps, the ``frontier`` and
``coverage`` done rules, each on one long-lived :class:`~grate.envs.ExplorationEnv`; and
random masked actions through a ``ParallelEnv`` of two workers wrapped in ``ActionMask``.
At every step of the single envs it checks that the graph is symmetric with degrees <= K and
that the belief only grows (a known cell never becomes unknown or changes); every
``--rebuild-every`` steps, that the incremental graph equals one rebuilt from scratch. On the
batched env it checks the same graph properties on the observations and that every action
respects the mask. Resident memory (this process and its children) is sampled every 100
episodes.

Prints one JSON object: ``episodes``, ``crashes``, ``invariant_violations``, ``rss_mb_start``,
``rss_mb_max``, ``rss_mb_end``, ``rss_slope_mb_per_1000`` (least-squares slope of the samples
after ``--warmup`` episodes), the steps, checks and rebuild comparisons made, the first
errors, and the wall time. Example::

    python benchmarks/soak.py --episodes 10000 --maps ../shared/maps/dungeon/test > soak.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import multiprocessing
import os
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_MAPS = ROOT.parent / "shared" / "maps" / "dungeon" / "test"
RSS_EVERY = 100  # episodes between memory samples
MAX_ERRORS = 5  # error messages kept in the output


def rss_mb() -> float:
    """Resident memory of this process and its live children, in MB (Linux ``/proc``)."""
    page = os.sysconf("SC_PAGE_SIZE")
    total = 0
    for pid in [os.getpid(), *(p.pid for p in multiprocessing.active_children())]:
        try:
            total += int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * page
        except (OSError, ValueError, IndexError):
            continue
    return total / 2**20


def slope_per_1000(samples: list[tuple[int, float]], warmup: int) -> float | None:
    """Least-squares slope of ``(episode, MB)`` samples after ``warmup``, in MB per 1000 episodes."""
    points = np.asarray([s for s in samples if s[0] >= warmup], dtype=np.float64)
    if len(points) < 2 or np.ptp(points[:, 0]) == 0:
        return None
    return float(np.polyfit(points[:, 0], points[:, 1], 1)[0] * 1000)


# ------------------------------------------------------------------------- invariants
class Violations:
    """Counts failed checks and keeps the first few messages."""

    def __init__(self) -> None:
        self.count = 0
        self.checks = 0
        self.messages: list[str] = []

    def check(self, ok: bool, message: str) -> None:
        self.checks += 1
        if not ok:
            self.count += 1
            if len(self.messages) < MAX_ERRORS:
                self.messages.append(message)


def table_symmetric(neighbours: np.ndarray, degree: np.ndarray) -> bool:
    """Every real slot ``i -> j`` of an ``(N, K)`` table with ``(N,)`` degrees has ``j -> i``."""
    n, k = neighbours.shape
    real = np.arange(k)[None, :] < degree[:, None]
    src = np.repeat(np.arange(n), k)[real.ravel()]
    dst = neighbours.ravel()[real.ravel()].astype(np.int64)
    forward = src * n + dst
    return bool(np.isin(dst * n + src, forward).all()) and not bool((src == dst).any())


class EpisodeChecker:
    """The per-step checks of one single-env episode (``callback`` of ``env.rollout``)."""

    def __init__(self, violations: Violations, rebuild_every: int, label: str) -> None:
        self.violations, self.rebuild_every, self.label = violations, rebuild_every, label
        self.previous: np.ndarray | None = None
        self.steps = 0
        self.rebuilds = 0

    def start(self, env) -> None:
        self.previous = None
        self.inspect(env)

    def __call__(self, env, _td=None) -> None:
        self.steps += 1
        self.inspect(env)

    def inspect(self, env) -> None:
        from grate.sim.belief import UNKNOWN
        from grate.testing import canonical_graph, rebuilt_graph

        episode, v, where = env.episode, self.violations, f"{self.label} map {env.episode.map.name}"
        g = episode.graph
        v.check(bool((g.degree <= g.config.k).all()), f"{where}: a node has more than K neighbours")
        v.check(table_symmetric(g.neighbours, g.degree), f"{where}: the neighbour table is not symmetric")
        belief = episode.belief
        if self.previous is not None:
            known = self.previous != UNKNOWN
            v.check(bool(np.array_equal(belief[known], self.previous[known])),
                    f"{where}: a known cell became unknown or changed")
        self.previous = belief.copy()
        if self.rebuild_every > 0 and self.steps % self.rebuild_every == 0:
            self.rebuilds += 1
            same = canonical_graph(g) == canonical_graph(rebuilt_graph(episode))
            v.check(same, f"{where}: the incremental graph differs from a rebuild")


def check_batched_step(td, violations: Violations) -> None:
    """Graph and mask checks on a batched observation ``(B, ...)`` and its action ``(B,)``."""
    from grate import keys

    neighbours = td[keys.NEIGHBOURS].numpy()
    edge_mask = td[keys.EDGE_MASK].numpy()
    counts = td[keys.NODE_COUNT].reshape(-1).numpy()
    action = td[keys.ACTION].reshape(-1).numpy()
    mask = td[keys.ACTION_MASK].numpy()
    for b in range(neighbours.shape[0]):
        degree = edge_mask[b].sum(-1)
        # Padding is explicit: valid slots come first.
        prefix = bool((edge_mask[b] == (np.arange(edge_mask.shape[-1])[None, :] < degree[:, None])).all())
        violations.check(prefix, "ParallelEnv: edge_mask is not a prefix of the slots")
        n = int(counts[b])
        violations.check(table_symmetric(neighbours[b, :n], degree[:n]), "ParallelEnv: the graph is not symmetric")
        violations.check(bool(mask[b, action[b]]), "ParallelEnv: an action outside the action mask")


# ---------------------------------------------------------------------------- variants
@dataclass
class Variant:
    label: str
    planner: str | None  # None: the batched env with random masked actions
    maps: str | None
    done_rule: str


def make_variants(maps: Path | None) -> list[Variant]:
    folders = [None] + ([str(maps)] if maps is not None else [])
    variants = [Variant(f"{planner}/{'benchmark' if folder else 'generated'}/{rule}", planner, folder, rule)
                for planner, folder, rule in itertools.product(("random", "utility"), folders, ("frontier", "coverage"))]
    variants.append(Variant("parallel/generated/frontier", None, None, "frontier"))
    return variants


def make_single_env(variant: Variant, max_steps: int, seed: int):
    from grate.envs import ExplorationEnv
    from grate.sim import SimConfig

    return ExplorationEnv(variant.maps, seed=seed, max_steps=max_steps, sim=SimConfig(done_rule=variant.done_rule))


def _parallel_worker_env(max_steps: int, seed: int):
    return make_single_env(Variant("parallel", None, None, "frontier"), max_steps, seed)


def make_parallel_env(max_steps: int, seed: int, workers: int = 2):
    from functools import partial

    from torchrl.envs import ActionMask, ParallelEnv, TransformedEnv

    makers = [partial(_parallel_worker_env, max_steps, seed + i) for i in range(workers)]
    env = TransformedEnv(ParallelEnv(workers, makers, mp_start_method="spawn"), ActionMask())
    env.set_seed(seed)
    return env


class Runner:
    """One long-lived env and planner per variant; :meth:`episode` runs the next episode."""

    def __init__(self, variant: Variant, max_steps: int, seed: int, rebuild_every: int, violations: Violations):
        from grate.planners import make_planner

        self.variant, self.max_steps, self.violations = variant, max_steps, violations
        if variant.planner is None:
            self.env = make_parallel_env(max_steps, seed)
            self.planner, self.checker = None, None
        else:
            self.env = make_single_env(variant, max_steps, seed)
            self.planner = make_planner(variant.planner, **({"seed": seed} if variant.planner == "random" else {}))
            self.checker = EpisodeChecker(violations, rebuild_every, variant.label)
        self.steps = 0

    def episode(self) -> int:
        """Run one episode (the batched env: until one of its envs is done); returns the episodes finished."""
        if self.planner is None:
            rollout = self.env.rollout(self.max_steps, break_when_any_done=True)
            for t in range(rollout.shape[1]):
                check_batched_step(rollout[:, t], self.violations)
            self.steps += int(rollout.shape[1])
            return max(1, int(rollout[("next", "done")][:, -1].sum()))
        td = self.env.reset()
        self.checker.start(self.env)
        rollout = self.env.rollout(self.max_steps, policy=self.planner, callback=self.checker, auto_reset=False,
                                   tensordict=td, break_when_any_done=True)
        # The rollout skips its callback after the final step.
        self.checker(self.env)
        self.steps += int(rollout.shape[0])
        return 1

    def close(self) -> None:
        if not self.env.is_closed:
            self.env.close()


def soak(episodes: int, maps: Path | None, *, max_steps: int, seed: int, rebuild_every: int,
         warmup: int, progress: bool = False) -> dict[str, Any]:
    """Run the soak (see the module docstring) and return its JSON-serialisable result;
    ``progress`` prints a JSON line to stderr at each memory sample (a long run can be followed,
    and what it found so far survives if it is stopped)."""
    violations = Violations()
    variants = make_variants(maps)
    runners = [Runner(v, max_steps, seed + 1000 * i, rebuild_every, violations) for i, v in enumerate(variants)]
    per_variant = {v.label: 0 for v in variants}
    crashes, errors = 0, []
    samples: list[tuple[int, float]] = []
    done, turn, next_sample = 0, 0, 0
    start = time.perf_counter()
    try:
        while done < episodes:
            if done >= next_sample:
                samples.append((done, rss_mb()))
                next_sample += RSS_EVERY
                if progress:
                    print(json.dumps({"episodes": done, "crashes": crashes, "invariant_violations": violations.count,
                                      "rss_mb": round(samples[-1][1], 1),
                                      "wall_s": round(time.perf_counter() - start, 1)}), file=sys.stderr, flush=True)
            runner = runners[turn % len(runners)]
            turn += 1
            try:
                finished = min(runner.episode(), episodes - done)
            except Exception:  # noqa: BLE001 - a crash is what this script counts
                crashes += 1
                finished = 1
                if len(errors) < MAX_ERRORS:
                    errors.append(f"{runner.variant.label}: {traceback.format_exc(limit=3)}")
                if progress:
                    print(f"crash in episode {done} ({runner.variant.label}):\n{traceback.format_exc()}",
                          file=sys.stderr, flush=True)
            done += finished
            per_variant[runner.variant.label] += finished
        samples.append((done, rss_mb()))
    finally:
        for runner in runners:
            runner.close()
    rss = [mb for _, mb in samples]
    checkers = [r.checker for r in runners if r.checker is not None]
    return {
        "episodes": done,
        "crashes": crashes,
        "invariant_violations": violations.count,
        "rss_mb_start": round(rss[0], 1),
        "rss_mb_max": round(max(rss), 1),
        "rss_mb_end": round(rss[-1], 1),
        "rss_slope_mb_per_1000": None if (s := slope_per_1000(samples, warmup)) is None else round(s, 3),
        "rss_warmup_episodes": warmup,
        "rss_samples": [[e, round(mb, 1)] for e, mb in samples],
        "steps": sum(r.steps for r in runners),
        "checks": violations.checks,
        "rebuild_comparisons": sum(c.rebuilds for c in checkers),
        "episodes_per_variant": per_variant,
        "benchmark_maps": maps is not None,
        "max_steps": max_steps,
        "errors": errors + violations.messages,
        "wall_s": round(time.perf_counter() - start, 1),
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--maps", default=str(DEFAULT_MAPS),
                        help="folder of benchmark PNG maps (skipped, and said so in the output, if absent)")
    parser.add_argument("--max-steps", type=int, default=128, help="episode cap (the env truncates there)")
    parser.add_argument("--rebuild-every", type=int, default=97,
                        help="compare the incremental graph with a rebuild every this many steps of a single env")
    parser.add_argument("--warmup", type=int, default=None,
                        help="episodes left out of the memory slope (default: a tenth of --episodes, at most 1000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--progress", action="store_true", help="a JSON line on stderr every 100 episodes")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be at least 1, got {args.episodes}")
    torch.set_num_threads(args.threads)
    maps = Path(args.maps) if args.maps and Path(args.maps).is_dir() else None
    warmup = min(1000, args.episodes // 10) if args.warmup is None else args.warmup
    result = soak(args.episodes, maps, max_steps=args.max_steps, seed=args.seed, rebuild_every=args.rebuild_every,
                  warmup=warmup, progress=args.progress)
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
