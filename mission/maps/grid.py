"""The move set on the grid and which moves are allowed from each cell.

The 26 moves are the unit steps to the neighbouring cells (faces, edges and corners). A move is
allowed when its target cell is free and, for a diagonal move, every cell it brushes (all cells
of the unit box spanned by the move) is free too: the straight segment between two free cell
centres then never crosses a blocked cell (no corner cutting).
"""

from __future__ import annotations

import itertools
from collections import deque

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

#: The 26 unit moves (dN, dE, dD) in cells, in a fixed order (the DQN's action indices).
MOVES: NDArray[np.int64] = np.array(
    [m for m in itertools.product((-1, 0, 1), repeat=3) if m != (0, 0, 0)], dtype=np.int64
)
N_MOVES = len(MOVES)
#: Length of each move in cells (1, sqrt 2 or sqrt 3).
MOVE_LENGTH_CELLS = np.linalg.norm(MOVES, axis=1)
#: Index of the opposite move.
OPPOSITE = np.array([int(np.flatnonzero((MOVES == -m).all(axis=1))[0]) for m in MOVES])
MOVE_INDEX = {tuple(int(x) for x in m): a for a, m in enumerate(MOVES)}


def allowed_moves(blocked: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Which of the 26 moves are allowed from each cell.

    Parameters
    ----------
    blocked : (Nx, Ny, Nz) occupancy of the inflated map.

    Returns
    -------
    (Nx, Ny, Nz, 26) bool; False from blocked cells too.
    """
    nx, ny, nz = blocked.shape
    free = np.zeros((nx + 2, ny + 2, nz + 2), dtype=bool)
    free[1:-1, 1:-1, 1:-1] = ~blocked

    def shifted(d: tuple[int, int, int]) -> NDArray[np.bool_]:
        return free[1 + d[0] : 1 + d[0] + nx, 1 + d[1] : 1 + d[1] + ny, 1 + d[2] : 1 + d[2] + nz]

    out = np.zeros((nx, ny, nz, N_MOVES), dtype=bool)
    for a, m in enumerate(MOVES):
        ok = shifted((0, 0, 0)).copy()
        for sub in itertools.product(*[(0, int(c)) if c else (0,) for c in m]):
            if sub != (0, 0, 0):
                ok &= shifted(sub)  # type: ignore[arg-type]
        out[..., a] = ok
    return out


def reachable_from(allowed: NDArray[np.bool_], start: tuple[int, int, int]) -> NDArray[np.bool_]:
    """Cells reachable from ``start`` through allowed moves (breadth-first search)."""
    shape = allowed.shape[:3]
    seen = np.zeros(shape, dtype=bool)
    if not allowed[start].any() and not np.any(allowed[start]):
        seen[start] = True
        return seen
    seen[start] = True
    queue: deque[tuple[int, int, int]] = deque([start])
    while queue:
        c = queue.popleft()
        for a in np.flatnonzero(allowed[c]):
            n = (c[0] + int(MOVES[a, 0]), c[1] + int(MOVES[a, 1]), c[2] + int(MOVES[a, 2]))
            if not seen[n]:
                seen[n] = True
                queue.append(n)
    return seen


def connected_components(blocked: NDArray[np.bool_]) -> NDArray[np.int32]:
    """Label the free cells by connectivity under the 26 moves (0 = blocked).

    Because a diagonal move needs every cell of its unit box free, it can always be replaced by
    face moves, so connectivity under the 26 moves is plain 6-connectivity of free cells.
    """
    labels, _ = ndimage.label(~blocked)
    return np.asarray(labels, dtype=np.int32)
