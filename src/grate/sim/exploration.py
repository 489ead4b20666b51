"""One exploration episode on one map: robot, sensor, belief, frontiers and graph.

Plain numpy (with numba kernels), no torch: the TorchRL and Gymnasium environments are thin
adapters over :class:`Exploration`.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from grate.maps.grid_map import GridMap
from grate.sim.belief import FREE, OCCUPIED, new_belief, sense
from grate.sim.frontiers import FrontierGrid
from grate.sim.graph import GraphConfig, InformativeGraph

DoneRule = Literal["frontier", "coverage", "explored"]


@dataclass(frozen=True)
class RewardConfig:
    """Reward ``frontier_weight * r_o + distance_weight * r_c + r_f``.

    Args:
        frontier_weight: per frontier cell observed (that stopped being a frontier).
        distance_weight: per pixel travelled (``r_c`` is minus the distance).
        completion_bonus: ``r_f``, paid on the step that completes exploration.
    """

    frontier_weight: float = 1.0 / 64.0
    distance_weight: float = 1.0 / 50.0
    completion_bonus: float = 20.0


@dataclass(frozen=True)
class SimConfig:
    """Simulation settings (pixels throughout).

    Args:
        sensor_range: LiDAR range.
        n_rays: LiDAR rays per scan, evenly spread over 360 degrees.
        graph: informative graph settings.
        frontier_min_unknown, frontier_max_unknown: a frontier cell has this many unknown
            neighbours among its 8.
        done_rule: ``"frontier"`` — complete when every node's utility is zero (no unvisited
            node observes ``graph.min_utility`` or more frontier cells; the training rule), or ``"coverage"`` — complete when at most
            ``coverage_unseen_px`` free pixels of the ground truth are unseen (the benchmark rule),
            or ``"explored"`` — complete once the explored fraction of the ground truth's free
            pixels reaches ``explored_threshold`` (for real maps, whose SLAM leaks keep the
            coverage rule from ever firing; map_server maps count only the free space
            connected to the start).
        coverage_unseen_px: threshold of the coverage rule.
        explored_threshold: threshold of the explored-fraction rule, in (0, 1].
        reward: reward weights.
    """

    sensor_range: float = 80.0
    n_rays: int = 720
    graph: GraphConfig = field(default_factory=GraphConfig)
    frontier_min_unknown: int = 2
    frontier_max_unknown: int = 7
    done_rule: DoneRule = "frontier"
    coverage_unseen_px: int = 250
    explored_threshold: float = 0.95
    reward: RewardConfig = field(default_factory=RewardConfig)

    def __post_init__(self) -> None:
        if self.done_rule not in ("frontier", "coverage", "explored"):
            raise ValueError(
                f"SimConfig.done_rule must be 'frontier', 'coverage' or 'explored', got {self.done_rule!r}"
            )
        if not 0.0 < self.explored_threshold <= 1.0:
            raise ValueError(f"SimConfig.explored_threshold must lie in (0, 1], got {self.explored_threshold!r}")
        if self.sensor_range <= 0 or self.n_rays < 1:
            raise ValueError("SimConfig.sensor_range must be > 0 and n_rays >= 1")

    def frontier_grid(self, belief: np.ndarray) -> FrontierGrid:
        """A :class:`~grate.sim.frontiers.FrontierGrid` of ``belief`` with these settings."""
        return FrontierGrid(belief, self.graph.frontier_cell, self.frontier_min_unknown, self.frontier_max_unknown)


@dataclass(frozen=True)
class StepOutcome:
    """What one move did."""

    reward: float
    terminated: bool
    distance: float
    observed_frontiers: int


class RobotOnGraph:
    """What planners and observations read of a robot on its informative graph: the
    accessors shared by an :class:`Exploration` episode and the planning API's live map.

    Subclasses set ``config`` (a :class:`SimConfig`), ``belief``, ``graph``
    (:class:`~grate.sim.graph.InformativeGraph`), ``current_node``, ``steps``,
    ``travel_distance`` and ``_frontier_grid``.
    """

    config: SimConfig
    belief: np.ndarray
    graph: InformativeGraph
    current_node: int
    steps: int
    travel_distance: float
    _frontier_grid: FrontierGrid

    @property
    def position(self) -> tuple[int, int]:
        """``(x, y)`` pixel of the node the robot stands on."""
        x, y = self.graph.positions[self.current_node]
        return int(x), int(y)

    @property
    def frontier_mask(self) -> np.ndarray:
        """``(H/cell, W/cell)`` bool pooled frontier grid."""
        return self._frontier_grid.mask

    @property
    def frontier_grid(self) -> FrontierGrid:
        """The belief's pooled ranks and frontier cells (:class:`~grate.sim.frontiers.FrontierGrid`)."""
        return self._frontier_grid

    @property
    def frontiers(self) -> np.ndarray:
        """``(F, 2)`` int32 frontier pixels (listed on demand: a scan of the whole grid)."""
        return self._frontier_grid.points

    def valid_slots(self) -> np.ndarray:
        """``(K,)`` bool mask of the current node's real neighbour slots."""
        return np.arange(self.config.graph.k) < self.graph.degree[self.current_node]

    def imagine(self, free: np.ndarray) -> Exploration:
        """An episode that goes on from the robot's state over another ground truth: the
        planners' what-if on a predicted map. It starts with a copy of the robot's belief,
        frontiers, graph, node and odometer; its scans and its done rule read ``free``.

        Args:
            free: ``(H, W)`` bool, the imagined ground truth; it must agree with the belief
                (free wherever the belief is free, not free wherever it is occupied).

        Raises:
            ValueError: ``free`` has another shape or contradicts the belief.
        """
        free = np.asarray(free, dtype=bool)
        if free.shape != self.belief.shape:
            raise ValueError(f"an imagined map must have the belief's shape {self.belief.shape}, got {free.shape}")
        seen_free = self.belief == FREE
        if (seen_free & ~free).any() or (free & (self.belief == OCCUPIED)).any():
            raise ValueError("an imagined map must agree with the belief: free where it is free, "
                             "not free where it is occupied")
        imagined = Exploration.__new__(Exploration)
        imagined.map = GridMap(free=free, start=self.position, name="imagined")
        imagined.config = self.config
        imagined.belief = self.belief.copy()
        imagined.graph = copy.deepcopy(self.graph)
        imagined._frontier_grid = copy.deepcopy(self._frontier_grid)
        imagined.current_node = self.current_node
        imagined.steps = self.steps
        imagined.travel_distance = self.travel_distance
        imagined.path = list(getattr(self, "path", [self.position]))
        imagined._free_total = int(free.sum())
        imagined._seen_free = int(seen_free.sum())
        return imagined


class Exploration(RobotOnGraph):
    """An exploration episode on ``grid_map``.

    Args:
        grid_map: the ground truth.
        config: simulation settings.

    The robot always stands on a graph node; :meth:`step` moves it along one of the current
    node's edges, senses at the new node and updates frontiers and graph.

    Examples:
        >>> from grate.maps import generate_dungeon
        >>> ep = Exploration(generate_dungeon(0))
        >>> outcome = ep.step(0) if ep.graph.degree[ep.current_node] else None
    """

    def __init__(self, grid_map: GridMap, config: SimConfig = SimConfig()):
        self.map = grid_map
        self.config = config
        self._free_total = int(grid_map.free.sum())
        self.reset()

    def reset(self) -> None:
        """Start the episode again: empty belief, robot at the start, one scan."""
        self.belief = new_belief(self.map.free.shape)
        self.graph = InformativeGraph(self.map.free.shape, self.map.start, self.config.graph)
        self.current_node = 0
        self.steps = 0
        self.travel_distance = 0.0
        self.path = [self.map.start]
        self._seen_free = 0
        self._frontier_grid = self.config.frontier_grid(self.belief)
        self._sense_and_update()
        self.graph.mark_visited(0)

    def copy(self) -> Exploration:
        """An independent copy of the episode's state that shares the (read-only) map."""
        return copy.deepcopy(self, memo={id(self.map): self.map})

    @property
    def explored_fraction(self) -> float:
        return self._seen_free / self._free_total

    @property
    def unseen_free(self) -> int:
        return self._free_total - self._seen_free

    @property
    def complete(self) -> bool:
        """Whether exploration is complete under the configured done rule."""
        if self.config.done_rule == "coverage":
            return self.unseen_free <= self.config.coverage_unseen_px
        if self.config.done_rule == "explored":
            return self.explored_fraction >= self.config.explored_threshold
        return not self.graph.utility.any()

    def step(self, slot: int) -> StepOutcome:
        """Move to the neighbour in ``slot`` of the current node, sense, update.

        Raises:
            ValueError: ``slot`` is not a real neighbour slot of the current node.
        """
        slot = int(slot)
        degree = int(self.graph.degree[self.current_node])
        if not 0 <= slot < degree:
            raise ValueError(
                f"action {slot} is not a valid neighbour slot of node {self.current_node} "
                f"(it has {degree} neighbours; respect the action mask)"
            )
        target = int(self.graph.neighbours[self.current_node, slot])
        (x0, y0), (x1, y1) = self.graph.positions[self.current_node], self.graph.positions[target]
        distance = math.hypot(float(x1 - x0), float(y1 - y0))
        self.current_node = target
        self.steps += 1
        self.travel_distance += distance
        self.path.append((int(x1), int(y1)))
        observed = self._sense_and_update()
        self.graph.mark_visited(target)
        terminated = self.complete
        rw = self.config.reward
        reward = rw.frontier_weight * observed - rw.distance_weight * distance
        if terminated:
            reward += rw.completion_bonus
        return StepOutcome(reward=reward, terminated=terminated, distance=distance, observed_frontiers=observed)

    def _sense_and_update(self) -> int:
        """Scan at the robot's node and update; returns the number of frontier cells observed."""
        x, y = self.position
        cfg = self.config
        new_free, _, bx0, by0, bx1, by1 = sense(self.map.free, self.belief, x, y, cfg.sensor_range, cfg.n_rays)
        self._seen_free += new_free
        box = (bx0, by0, bx1, by1)
        observed = self._frontier_grid.update(self.belief, box) if bx0 <= bx1 else 0
        self.graph.update(self.belief, self._frontier_grid.mask, box)
        return observed


__all__ = ["DoneRule", "Exploration", "RewardConfig", "SimConfig", "StepOutcome"]
