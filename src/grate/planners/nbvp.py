"""Receding-horizon next-best-view planning (Bircher et al. 2016), in 2D on the belief.

Each decision grows a rapidly-exploring random tree in known free space from the robot:
``vertices`` vertices, edges of at most ``step`` px, samples drawn uniformly within
``sample_radius`` px of the robot, each edge a clear segment of known-free pixels. A
vertex's *gain* is the number of unknown pixels a scan from it would see (rays cross
unknown pixels and stop at known walls: the optimistic view of NBVP), discounted by the
path length ``c`` from the robot; a branch accumulates the gains of its vertices::

    value(v) = value(parent(v)) + gain(v) · exp(-λ · c(v))

The robot executes the start of the best branch: the first vertex on it that is nearest to
a graph node other than the current one gives the goal node, and the robot takes the first
hop of the shortest graph path to it. When no branch sees ``min_gain`` unknown pixels (the
tree cannot reach the remaining frontier), it falls back to the nearest node with positive
utility, then to the nearest unvisited node.

The tree's random samples come from a generator seeded by the planner's ``seed``, the map's
name and the decision step, so evaluations repeat exactly in any worker process.

The planner reads the robot's own knowledge only (belief and graph of the episode, see
:class:`~grate.planners.episode.EpisodePlanner`), never the map.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from grate.envs.observation import path_distances
from grate.planners.base import register_planner
from grate.planners.episode import EpisodePlanner, SlotDecision, slot_scores
from grate.sim.belief import first_blocking_code
from grate.sim.exploration import Exploration

__all__ = ["NextBestViewPlanner", "NextBestViewConfig", "grow_tree", "view_gains"]


@numba.njit(cache=True, nogil=True)
def grow_tree(belief, root, samples, vertices, step):
    """A rapidly-exploring random tree in the belief's known free space.

    Each sample pulls the nearest vertex towards it by at most ``step`` px; the new vertex
    is kept when it is a known-free pixel joined to that vertex by a clear segment. Growth
    stops after ``vertices`` vertices or when the samples run out.

    **Shapes:** ``belief (H, W)`` uint8, ``root (2,)``, ``samples (S, 2)`` float px →
    ``points (V, 2)`` int64 (``points[0]`` is the root), ``parent (V,)`` int64 (-1 at the
    root), ``cost (V,)`` float64 path length from the root.
    """
    points = np.zeros((vertices, 2), dtype=np.int64)
    parent = np.full(vertices, -1, dtype=np.int64)
    cost = np.zeros(vertices)
    points[0, 0] = root[0]
    points[0, 1] = root[1]
    n = 1
    h, w = belief.shape
    for s in range(samples.shape[0]):
        if n >= vertices:
            break
        best = 0
        best_d2 = np.inf
        for v in range(n):
            dx = samples[s, 0] - points[v, 0]
            dy = samples[s, 1] - points[v, 1]
            d2 = dx * dx + dy * dy
            if d2 < best_d2:
                best_d2 = d2
                best = v
        length = math.sqrt(best_d2)
        if length < 1.0:
            continue
        scale = min(1.0, step / length)
        x = int(round(points[best, 0] + scale * (samples[s, 0] - points[best, 0])))
        y = int(round(points[best, 1] + scale * (samples[s, 1] - points[best, 1])))
        if x < 0 or y < 0 or x >= w or y >= h or belief[y, x] != 1:
            continue
        if first_blocking_code(belief, points[best, 0], points[best, 1], x, y) != 1:
            continue
        points[n, 0] = x
        points[n, 1] = y
        parent[n] = best
        cost[n] = cost[best] + math.hypot(x - points[best, 0], y - points[best, 1])
        n += 1
    return points[:n], parent[:n], cost[:n]


@numba.njit(cache=True, nogil=True)
def view_gains(belief, points, sensor_range, n_rays):
    """Unknown pixels a scan from each point would see: rays of ``sensor_range`` px cross
    unknown pixels and stop at the first known wall; each pixel counts once per point.

    **Shapes:** ``belief (H, W)`` uint8, ``points (V, 2)`` int px → ``(V,)`` int64.
    """
    h, w = belief.shape
    stamp = np.full((h, w), -1, dtype=np.int64)  # the last point that counted each pixel
    gains = np.zeros(points.shape[0], dtype=np.int64)
    for v in range(points.shape[0]):
        ox = points[v, 0] + 0.5
        oy = points[v, 1] + 0.5
        for r in range(n_rays):
            angle = 2.0 * math.pi * r / n_rays
            dx = math.cos(angle)
            dy = math.sin(angle)
            # Unit steps along the ray: at most one pixel is skipped diagonally, which a
            # neighbouring ray covers at these ranges.
            for t in range(int(sensor_range) + 1):
                x = int(ox + t * dx)
                y = int(oy + t * dy)
                if x < 0 or y < 0 or x >= w or y >= h:
                    break
                code = belief[y, x]
                if code == 2:
                    break
                if code == 0 and stamp[y, x] != v:
                    stamp[y, x] = v
                    gains[v] += 1
    return gains


@dataclass
class NextBestViewConfig:
    """Options of :class:`NextBestViewPlanner` (mirrored by ``conf/planner/nbvp.yaml``).

    Args:
        name: registry name.
        temperature: 0 greedy; > 0 also emits ``probs`` / ``logits``.
        vertices: tree vertices per decision (the root included).
        step: longest tree edge, px.
        sample_radius: samples are drawn within this many px of the robot.
        decay: λ per px of path in ``gain · exp(-λ · c)``.
        n_rays: rays of the gain's simulated scan.
        min_gain: smallest branch value worth following; below it, the frontier fallback
            (150 and λ = 0.02 were chosen on 50 training maps: with 20 and λ = 0.01 the
            robot chased the last few unknown pixels and 35 % of 20 episodes hit the step cap).
        seed: seed of the tree's samples.
    """

    name: str = "nbvp"
    temperature: float = 0.0
    vertices: int = 40
    step: float = 30.0
    sample_radius: float = 160.0
    decay: float = 0.02
    n_rays: int = 180
    min_gain: float = 150.0
    seed: int = 0


@register_planner("nbvp", config=NextBestViewConfig)
class NextBestViewPlanner(EpisodePlanner):
    """Receding-horizon next-best-view exploration: follow the random tree's best branch.

    See :mod:`grate.planners.nbvp`. As a policy it needs :meth:`attach` (the evaluation
    runner attaches it); :meth:`decide` labels any
    :class:`~grate.sim.exploration.Exploration` state.

    Args:
        temperature: 0 acts greedily; > 0 also writes ``probs`` and ``logits`` (scores
            ``C_min / C_s``, ``C_s`` the path cost to the goal node via slot ``s``).
        vertices, step, sample_radius, decay, n_rays, min_gain, seed: see
            :class:`NextBestViewConfig`.

    Examples:
        >>> from grate.maps import generate_dungeon
        >>> episode = Exploration(generate_dungeon(0, 320, 240))
        >>> decision = NextBestViewPlanner(seed=1).decide(episode)
        >>> bool(episode.valid_slots()[decision.slot])
        True
    """

    def __init__(
        self,
        temperature: float = 0.0,
        vertices: int = 40,
        step: float = 30.0,
        sample_radius: float = 160.0,
        decay: float = 0.02,
        n_rays: int = 180,
        min_gain: float = 150.0,
        seed: int = 0,
    ):
        super().__init__(temperature=temperature)
        if int(vertices) < 2 or int(n_rays) < 1:
            raise ValueError(f"vertices must be >= 2 and n_rays >= 1, got {vertices!r} and {n_rays!r}")
        for label, value in (("step", step), ("sample_radius", sample_radius)):
            if not (math.isfinite(float(value)) and float(value) > 0):
                raise ValueError(f"{label} must be a positive number of px, got {value!r}")
        if not (math.isfinite(float(decay)) and float(decay) >= 0):
            raise ValueError(f"decay (λ, per pixel) must be a finite number >= 0, got {decay!r}")
        self.vertices = int(vertices)
        self.step = float(step)
        self.sample_radius = float(sample_radius)
        self.decay = float(decay)
        self.n_rays = int(n_rays)
        self.min_gain = float(min_gain)
        self.seed = int(seed)

    def options(self) -> dict[str, Any]:
        return {
            "temperature": self.temperature,
            "vertices": self.vertices,
            "step": self.step,
            "sample_radius": self.sample_radius,
            "decay": self.decay,
            "n_rays": self.n_rays,
            "min_gain": self.min_gain,
            "seed": self.seed,
        }

    def _samples(self, episode: Exploration) -> np.ndarray:
        """``(S, 2)`` px: uniform in the disc of ``sample_radius`` around the robot."""
        rng = np.random.default_rng([self.seed, zlib.crc32(episode.map.name.encode()), episode.steps])
        count = 30 * self.vertices  # the tree stops early once it has its vertices
        radius = self.sample_radius * np.sqrt(rng.random(count))
        angle = 2 * np.pi * rng.random(count)
        return np.asarray(episode.position, dtype=np.float64) + np.stack([radius * np.cos(angle), radius * np.sin(angle)], 1)

    def decide(self, episode: Exploration) -> SlotDecision:
        graph = episode.graph
        current = episode.current_node
        positions = graph.positions
        dist = path_distances(positions, graph.neighbours, graph.degree, current)
        points, parent, cost = grow_tree(
            episode.belief, np.asarray(episode.position, dtype=np.int64), self._samples(episode), self.vertices, self.step
        )
        gain = view_gains(episode.belief, points, float(episode.config.sensor_range), self.n_rays)
        value = gain * np.exp(-self.decay * cost)
        for v in range(1, points.shape[0]):  # parents come before their children
            value[v] += value[parent[v]]
        goal = None
        if points.shape[0] > 1 and value[1:].max() >= self.min_gain:
            goal = self._branch_goal(points, parent, 1 + int(np.argmax(value[1:])), positions, dist, current)
        if goal is None:
            goal = self._fallback(graph, dist, current)
        valid = episode.valid_slots()
        neighbours = graph.neighbours[current]
        edge = np.hypot(*(positions[neighbours] - positions[current]).T.astype(np.float64))
        if goal is None:
            return slot_scores(valid, edge)
        from_goal = path_distances(positions, graph.neighbours, graph.degree, goal)
        return slot_scores(valid, edge + from_goal[neighbours])

    @staticmethod
    def _branch_goal(points, parent, best, positions, dist, current) -> int | None:
        """The graph node of the best branch's first vertex (or the next one along the
        branch whose nearest reachable node is not the current node)."""
        branch = [best]
        while parent[branch[-1]] > 0:
            branch.append(int(parent[branch[-1]]))
        reachable = np.flatnonzero(np.isfinite(dist))
        for vertex in reversed(branch):  # from the root's child outwards
            gap = np.hypot(*(positions[reachable] - points[vertex]).T.astype(np.float64))
            node = int(reachable[np.argmin(gap)])
            if node != current:
                return node
        return None

    @staticmethod
    def _fallback(graph, dist, current) -> int | None:
        """The nearest node with positive utility, else the nearest unvisited node."""
        reachable = np.isfinite(dist)
        reachable[current] = False
        for pool in (reachable & (graph.utility > 0), reachable & ~graph.visited):
            if pool.any():
                return int(np.argmin(np.where(pool, dist, np.inf)))
        return None
