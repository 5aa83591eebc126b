"""The grid world of Problem 1 with Gymnasium's ``reset(seed)``/``step`` protocol (numpy only).

An episode is one planning problem: a map, a start cell and a goal cell. The agent moves one of
the 26 unit moves per step; moves into inflated obstacles, out of the map and into cells already
visited in this episode are masked (``info["action_mask"]``), so an episode never collides and
never loops. It ends when the goal is reached (``terminated``), when no move is left (a dead end,
``terminated`` with a penalty) or after ``max_steps`` (also ``terminated``, with the same
penalty: see ``step``).

Observation (egocentric, so one model serves maps of any size; it holds no search result):

* ``grid`` (3, 2r+1, 2r+1, 2r_d+1) float32 crop centred on the agent: inflated obstacles (the
  outside of the map counts as obstacle), the goal cell if it is in view, cells visited so far;
* ``vector`` (38,) float32: goal offset in cells divided by the map size (3), its Euclidean
  length in cells / size (1), the unit direction to the goal (3), the previous move one-hot
  (26 moves + "none", 27), the offset from the agent to the current segment's anchor (below)
  in cells / size (3) and its length (1).

Reward: minus the change of the *predicted flown F* (``mission.plan.flown``) of the waypoints
the path so far would be flown through, in units of one 0.5 m horizontal segment, plus
potential-based shaping ``gamma * Phi(s') - Phi(s)`` with ``Phi = -(flown-cost lower bound to
the goal)``; shaping of this form leaves the optimal policy unchanged (Ng, Harada & Russell
1999) and only speeds learning. The waypoints are built as the agent moves: the current segment
runs from its *anchor* (a kept waypoint) to the agent; a move that keeps the new cell in sight
of the anchor (``mission.plan.sight``) only lengthens that segment, one that does not keeps the
previous cell as a waypoint and starts a new segment there. The return is therefore minus the
predicted F of those waypoints (telescoped shaping aside); the planner later picks the best
waypoints along the path (``sight.best_waypoints``), which costs at most that.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mission.maps.generator import random_map
from mission.maps.grid import MOVES, N_MOVES, allowed_moves, connected_components
from mission.maps.model import MapSpec
from mission.plan.costs import NO_MOVE
from mission.plan.flown import SegmentCosts, segment_cost_kernel
from mission.plan.sight import clear_in_cells

Cell = tuple[int, int, int]
#: Map seeds below this are reserved for evaluation and benchmarks; training draws above it.
HELD_OUT_SEEDS = 1_000_000
VECTOR_SIZE = 3 + 1 + 3 + N_MOVES + 1 + 4


@dataclass(frozen=True, slots=True)
class WorldConfig:
    """Settings of the grid world (part of every model file)."""

    size: int = 16
    """random maps: cells along N and E (height max(4, size // 2))"""
    density_min: float = 0.1
    """random maps: least fraction of interior cells blocked after inflation"""
    density_max: float = 0.25
    """random maps: largest fraction of interior cells blocked after inflation"""
    shapes: tuple[str, ...] = ("box", "cylinder")
    """random maps: obstacle kinds"""
    crop_radius: int = 4
    """observation: half-width of the egocentric crop along N and E, cells"""
    crop_radius_d: int = 3
    """observation: half-height of the egocentric crop along D, cells"""
    max_steps_factor: float = 3.0
    """episode limit: this many times the Chebyshev distance start-goal, plus 10 steps"""
    episodes_per_map: int = 4
    """training: episodes (new start and goal) played on one random map before drawing another"""
    min_separation: float = 0.25
    """training: least start-goal distance as a fraction of the map's horizontal size"""
    dead_end_penalty: float = 20.0
    """reward on reaching a cell with no unvisited free neighbour, in straight-move units"""
    gamma: float = 0.99
    """discount used by the shaping term (must equal the learner's gamma)"""
    resolution_m: float = 0.5
    """cell size (m) of the random maps; segment costs are evaluated in metres"""
    floating: bool = False
    """random maps: some obstacles float in the air (neither on the floor nor the ceiling)"""
    room_jitter: bool = False
    """training: draw each room's N and E sizes in [5/8 size, size] and its height in
    [5, max(4, size // 2)] cells, so rooms of other proportions (the indoor room is 16x12x6)
    are in distribution"""

    @property
    def crop_shape(self) -> tuple[int, int, int]:
        """Spatial shape of the observation crop."""
        r, rd = self.crop_radius, self.crop_radius_d
        return 2 * r + 1, 2 * r + 1, 2 * rd + 1


@dataclass(frozen=True, slots=True)
class Problem:
    """One planning problem: the inflated grid plus start and goal cells."""

    blocked: NDArray[np.bool_]
    allowed: NDArray[np.bool_]
    start: Cell
    goal: Cell
    spec: MapSpec | None = None


def make_problem(spec: MapSpec, start: Cell, goal: Cell) -> Problem:
    """Rasterise a map into a ``Problem`` (inflated occupancy and allowed moves)."""
    blocked = spec.blocked()
    return Problem(
        blocked=blocked, allowed=allowed_moves(blocked), start=start, goal=goal, spec=spec
    )


class GridWorld:
    """Gymnasium-like environment over random (or given) maps; see the module docstring."""

    def __init__(self, config: WorldConfig, costs: SegmentCosts) -> None:
        self.config = config
        self.costs = costs
        self._params = costs.params
        res = config.resolution_m
        self.unit_cost = self._f(np.zeros(3), np.array([res, 0.0, 0.0]))
        self.np_random = np.random.default_rng()
        self._episodes_on_map = 0
        self._map: (
            tuple[NDArray[np.bool_], NDArray[np.bool_], NDArray[np.int32], MapSpec] | None
        ) = None
        self.problem: Problem | None = None

    # -- Gymnasium protocol -------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[tuple[NDArray[np.float32], NDArray[np.float32]], dict[str, Any]]:
        """Start an episode; ``options={"problem": Problem}`` plays a given problem.

        ``seed`` re-seeds the environment's only random generator (as in Gymnasium).
        """
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
            self._episodes_on_map = 0
            self._map = None
        if options and "problem" in options:
            self.problem = options["problem"]
        else:
            self.problem = self._random_problem()
        p = self.problem
        r, rd = self.config.crop_radius, self.config.crop_radius_d
        pad = ((r, r), (r, r), (rd, rd))
        self._blocked_pad = np.pad(p.blocked, pad, constant_values=True).astype(np.float32)
        self._visited_pad = np.zeros_like(self._blocked_pad)
        self._goal_pad = np.zeros_like(self._blocked_pad)
        self._goal_pad[p.goal[0] + r, p.goal[1] + r, p.goal[2] + rd] = 1.0
        self.cell = p.start
        self.prev = NO_MOVE
        self.steps = 0
        self.cost = 0.0
        self.anchor = p.start
        self._frozen = 0.0
        self._tail = 0.0
        self.moves: list[int] = []
        self._visit(self.cell)
        cheb = int(np.max(np.abs(np.subtract(p.goal, p.start))))
        self.max_steps = int(self.config.max_steps_factor * cheb) + 10
        self._norm = float(max(p.blocked.shape))
        return self._obs(), self._info()

    def step(
        self, action: int
    ) -> tuple[tuple[NDArray[np.float32], NDArray[np.float32]], float, bool, bool, dict[str, Any]]:
        """Apply a move; a masked move is a programming error (``ValueError``)."""
        a = int(action)
        mask = self.action_mask()
        if not mask[a]:
            raise ValueError(f"move {a} is masked at cell {self.cell}")
        assert self.problem is not None
        phi_before = self._potential(self.cell)
        old = self.cell
        self.cell = (
            self.cell[0] + int(MOVES[a, 0]),
            self.cell[1] + int(MOVES[a, 1]),
            self.cell[2] + int(MOVES[a, 2]),
        )
        anchor = np.asarray(self.anchor, dtype=np.float64) + 0.5
        new = np.asarray(self.cell, dtype=np.float64) + 0.5
        if clear_in_cells(self.problem.blocked, anchor, new):
            tail = self._f(anchor, new)
        else:  # the previous cell becomes a waypoint; a new segment starts there
            self._frozen += self._tail
            self.anchor = old
            tail = self._f(np.asarray(old, dtype=np.float64) + 0.5, new)
        self._tail = tail
        move_cost = self._frozen + tail - self.cost
        self.prev = a
        self.steps += 1
        self.cost = self._frozen + tail
        self.moves.append(a)
        self._visit(self.cell)
        at_goal = self.cell == self.problem.goal
        phi_after = 0.0 if at_goal else self._potential(self.cell)
        reward = -move_cost / self.unit_cost + self.config.gamma * phi_after - phi_before
        terminated = at_goal
        dead_end = False
        if not at_goal and not self.action_mask().any():
            terminated = dead_end = True
            reward -= self.config.dead_end_penalty
        truncated = False
        if not terminated and self.steps >= self.max_steps:
            # Running out of steps ends the episode as a failure, penalised like a dead end:
            # with a cost that charges segments (not moves), wandering in long straight lines
            # is nearly free, so an unpenalised time-out would be worth more than the goal.
            terminated = True
            reward -= self.config.dead_end_penalty
        info = self._info()
        info["dead_end"] = dead_end
        info["success"] = at_goal
        return self._obs(), float(reward), terminated, truncated, info

    # -- helpers ------------------------------------------------------------------------------
    def action_mask(self) -> NDArray[np.bool_]:
        """Moves allowed now: into free cells, without corner cutting, not yet visited."""
        assert self.problem is not None
        allowed = self.problem.allowed[self.cell]
        r, rd = self.config.crop_radius, self.config.crop_radius_d
        nxt = np.asarray(self.cell) + MOVES + np.array([r, r, rd])
        unvisited = self._visited_pad[nxt[:, 0], nxt[:, 1], nxt[:, 2]] == 0.0
        return np.asarray(allowed & unvisited)

    def _visit(self, cell: Cell) -> None:
        r, rd = self.config.crop_radius, self.config.crop_radius_d
        self._visited_pad[cell[0] + r, cell[1] + r, cell[2] + rd] = 1.0

    def _f(self, a_cells: NDArray[np.float64], b_cells: NDArray[np.float64]) -> float:
        res = self.config.resolution_m
        return float(segment_cost_kernel(a_cells * res, b_cells * res, *self._params))

    def _potential(self, cell: Cell) -> float:
        assert self.problem is not None
        res = self.config.resolution_m
        lb = self.costs.lower_bound(np.asarray(cell) * res, np.asarray(self.problem.goal) * res)
        return -float(lb) / self.unit_cost

    def _obs(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        assert self.problem is not None
        r, rd = self.config.crop_radius, self.config.crop_radius_d
        i, j, k = self.cell
        sl = (slice(i, i + 2 * r + 1), slice(j, j + 2 * r + 1), slice(k, k + 2 * rd + 1))
        grid = np.stack([self._blocked_pad[sl], self._goal_pad[sl], self._visited_pad[sl]])
        offset = np.subtract(self.problem.goal, self.cell).astype(np.float32)
        dist = float(np.linalg.norm(offset))
        vec = np.zeros(VECTOR_SIZE, dtype=np.float32)
        vec[0:3] = offset / self._norm
        vec[3] = dist / self._norm
        vec[4:7] = offset / dist if dist > 0 else 0.0
        vec[7 + self.prev] = 1.0
        to_anchor = np.subtract(self.anchor, self.cell).astype(np.float32)
        vec[34:37] = to_anchor / self._norm
        vec[37] = float(np.linalg.norm(to_anchor)) / self._norm
        return grid, vec

    def _info(self) -> dict[str, Any]:
        return {"action_mask": self.action_mask(), "cell": self.cell, "steps": self.steps}

    def _random_problem(self) -> Problem:
        cfg = self.config
        rng = self.np_random
        if self._map is None or self._episodes_on_map >= cfg.episodes_per_map:
            seed = int(rng.integers(HELD_OUT_SEEDS, 2**31 - 1))
            shape = None
            if cfg.room_jitter:
                lo_ne, hi_d = max(6, (5 * cfg.size) // 8), max(4, cfg.size // 2)
                shape = (
                    int(rng.integers(lo_ne, cfg.size + 1)),
                    int(rng.integers(lo_ne, cfg.size + 1)),
                    int(rng.integers(min(5, hi_d), hi_d + 1)),
                )
            density = (cfg.density_min, cfg.density_max)
            spec = random_map(
                seed, cfg.size, density, cfg.shapes, shape=shape, floating=cfg.floating
            )
            blocked = spec.blocked()
            self._map = (blocked, allowed_moves(blocked), connected_components(blocked), spec)
            self._episodes_on_map = 0
        self._episodes_on_map += 1
        blocked, allowed, comp, spec = self._map
        free = np.argwhere(~blocked)
        min_sep = cfg.min_separation * max(blocked.shape[0], blocked.shape[1])
        idx = np.indices(blocked.shape).transpose(1, 2, 3, 0)
        for _ in range(50):
            s = tuple(int(x) for x in free[int(rng.integers(len(free)))])
            ok = (comp == comp[s]) & (np.linalg.norm(idx - np.asarray(s), axis=-1) >= min_sep)
            cand = np.argwhere(ok)
            if len(cand):
                g = tuple(int(x) for x in cand[int(rng.integers(len(cand)))])
                return Problem(blocked, allowed, s, g, spec)  # type: ignore[arg-type]
        self._map = None  # this map has no usable pair: draw another
        self._episodes_on_map = cfg.episodes_per_map
        return self._random_problem()


def greedy_heuristic_moves(problem: Problem, max_steps: int) -> list[int] | None:
    """The simple baseline: take the unvisited allowed move minimising its length + distance-to-go.

    Returns the move list if it reaches the goal, ``None`` if it gets stuck or runs out of steps.
    """
    from mission.maps.grid import MOVE_LENGTH_CELLS

    cell = np.asarray(problem.start)
    goal = np.asarray(problem.goal)
    visited = {tuple(cell)}
    moves: list[int] = []
    for _ in range(max_steps):
        if tuple(cell) == problem.goal:
            return moves
        cand = np.flatnonzero(problem.allowed[tuple(cell)])
        nxt = cell + MOVES[cand]
        fresh = np.array([tuple(n) not in visited for n in nxt], dtype=bool)
        cand, nxt = cand[fresh], nxt[fresh]
        if cand.size == 0:
            return None
        score = MOVE_LENGTH_CELLS[cand] + np.linalg.norm(nxt - goal, axis=1)
        best = int(np.argmin(score))
        cell = nxt[best]
        visited.add(tuple(cell))
        moves.append(int(cand[best]))
    return moves if tuple(cell) == problem.goal else None
