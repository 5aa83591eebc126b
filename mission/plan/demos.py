"""Demonstrations for the DQN: exact plans turned into the grid world's moves (DQfD).

DQfD (Hester et al., "Deep Q-learning from Demonstrations", AAAI 2018) trains a DQN on its own
transitions plus a few demonstrated ones, adding to the TD loss a large-margin loss that makes
the demonstrated move's Q value exceed every other move's by a margin. Here the demonstrator is
the exact planner (``mission.plan.anyangle``) on *training* maps (map seeds above
``HELD_OUT_SEEDS``, like every other training problem): its waypoints are joined by 26-move grid
paths that hug each straight segment, so the moves' cells contain the waypoints and the best
in-sight waypoints along them (``sight.best_waypoints``) can be the exact plan again. The DQN
still learns the environment's reward (minus the predicted flown F, ``gridworld``); the
demonstrations only add examples of good moves.
"""

from __future__ import annotations

import heapq

import numpy as np
from numpy.typing import NDArray

from mission.errors import PlanningError
from mission.maps.grid import MOVE_LENGTH_CELLS, MOVES
from mission.plan.flown import SegmentCosts
from mission.plan.gridworld import Cell, Problem

#: Cost per cell of distance from the segment, against one cell of path length.
LINE_WEIGHT = 4.0


def _dist_to_segment(
    p: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]
) -> float:
    ab = b - a
    den = float(ab @ ab)
    t = 0.0 if den == 0.0 else min(max(float((p - a) @ ab) / den, 0.0), 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


def _hug(problem: Problem, a: Cell, b: Cell, used: set[Cell]) -> list[int] | None:
    """Least (length + LINE_WEIGHT x distance from the line a-b) move path a -> b (A*)."""
    pa, pb = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    best: dict[Cell, float] = {a: 0.0}
    back: dict[Cell, tuple[Cell, int]] = {}
    heap: list[tuple[float, float, Cell]] = [(float(np.linalg.norm(pb - pa)), 0.0, a)]
    shape = problem.blocked.shape
    while heap:
        _, g, c = heapq.heappop(heap)
        if c == b:
            moves: list[int] = []
            while c != a:
                c, m = back[c]
                moves.append(m)
            return moves[::-1]
        if g > best.get(c, np.inf):
            continue
        for m in np.flatnonzero(problem.allowed[c]):
            n = (c[0] + int(MOVES[m, 0]), c[1] + int(MOVES[m, 1]), c[2] + int(MOVES[m, 2]))
            if n in used and n != b:
                continue
            if not (0 <= n[0] < shape[0] and 0 <= n[1] < shape[1] and 0 <= n[2] < shape[2]):
                continue
            pn = np.asarray(n, dtype=np.float64)
            gn = g + float(MOVE_LENGTH_CELLS[m]) + LINE_WEIGHT * _dist_to_segment(pn, pa, pb)
            if gn < best.get(n, np.inf) - 1e-12:
                best[n] = gn
                back[n] = (c, int(m))
                heapq.heappush(heap, (gn + float(np.linalg.norm(pb - pn)), gn, n))
    return None


def moves_through(problem: Problem, waypoint_cells: list[Cell]) -> list[int] | None:
    """Grid moves from the start through the cells of the waypoints to the goal, or ``None``.

    Each leg hugs the straight segment between consecutive waypoint cells; no cell is visited
    twice (the grid world's mask), so a leg that would have to cross an earlier one fails.
    """
    cells = [problem.start, *[c for c in waypoint_cells if c not in (problem.start,)]]
    if cells[-1] != problem.goal:
        cells.append(problem.goal)
    used: set[Cell] = {problem.start}
    moves: list[int] = []
    cur = problem.start
    for nxt in cells[1:]:
        if nxt == cur:
            continue
        leg = _hug(problem, cur, nxt, used)
        if leg is None:
            return None
        for m in leg:
            cur = (cur[0] + int(MOVES[m, 0]), cur[1] + int(MOVES[m, 1]), cur[2] + int(MOVES[m, 2]))
            if cur in used:
                return None
            used.add(cur)
        moves += leg
    return moves


def exact_demo(problem: Problem, costs: SegmentCosts) -> list[int] | None:
    """The exact planner's plan for a problem (which must carry its map) as grid moves."""
    from mission.plan.anyangle import plan_any_angle

    spec = problem.spec
    if spec is None:
        raise ValueError("a demonstration needs the problem's map (Problem.spec)")
    s, g = spec.cell_center(problem.start), spec.cell_center(problem.goal)
    try:
        plan = plan_any_angle(spec, problem.blocked, s, g, costs)
    except PlanningError:
        return None
    return moves_through(problem, [spec.cell_of(p) for p in plan.points_ned_m[1:-1]])
