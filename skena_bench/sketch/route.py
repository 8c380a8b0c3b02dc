"""Stage 2a: an A* route between start and goal on the layout."""

from __future__ import annotations

import heapq
import math

import numpy as np
from numba import njit
from scipy import ndimage

from skena_bench.config import TaskConfig
from skena_bench.sketch.occupancy import OccupancyMap

_TASK = TaskConfig()


def astar(passable: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]]:
    """Shortest 8-connected cell path from ``start`` to ``goal`` (octile heuristic); [] if none."""
    rows, cols = passable.shape
    for name, (r, c) in (("start", start), ("goal", goal)):
        if not (0 <= r < rows and 0 <= c < cols and passable[r, c]):
            raise ValueError(f"A* {name} cell {(r, c)} is not passable")
    cells = _astar(np.ascontiguousarray(passable, dtype=np.bool_), int(start[0]), int(start[1]), int(goal[0]),
                   int(goal[1]))  # fmt: skip
    return [(int(r), int(c)) for r, c in cells]


@njit(cache=True)
def _astar(passable, sr, sc, gr, gc):  # pragma: no cover - compiled
    """The search behind ``astar``, compiled: the heap holds (f, g, row, col), so ties break as they always
    did in the pure-Python version (by g, then row, then column), and the route is the same cell for cell."""
    rows, cols = passable.shape
    g = np.full((rows, cols), np.inf)
    parent = np.full((rows, cols, 2), -1, dtype=np.int64)
    closed = np.zeros((rows, cols), dtype=np.bool_)
    sqrt2 = math.sqrt(2.0)
    moves = ((-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
             (-1, -1, sqrt2), (-1, 1, sqrt2), (1, -1, sqrt2), (1, 1, sqrt2))  # fmt: skip
    dr0, dc0 = abs(sr - gr), abs(sc - gc)
    g[sr, sc] = 0.0
    heap = [((dr0 + dc0) + (sqrt2 - 2) * min(dr0, dc0), 0.0, sr, sc)]
    while len(heap) > 0:
        _, cost, r, c = heapq.heappop(heap)
        if r == gr and c == gc:
            path = [(r, c)]
            while parent[r, c, 0] >= 0:
                r, c = parent[r, c, 0], parent[r, c, 1]
                path.append((r, c))
            path.reverse()
            return path
        if closed[r, c]:
            continue
        closed[r, c] = True
        for dr, dc, step in moves:
            nr, nc = r + dr, c + dc
            if not (0 <= nr < rows and 0 <= nc < cols) or not passable[nr, nc] or closed[nr, nc]:
                continue
            # No corner cutting: a diagonal needs both side cells passable.
            if dr != 0 and dc != 0 and not (passable[r + dr, c] and passable[r, c + dc]):
                continue
            new = cost + step
            if new < g[nr, nc]:
                g[nr, nc] = new
                parent[nr, nc, 0], parent[nr, nc, 1] = r, c
                hr, hc = abs(nr - gr), abs(nc - gc)
                heapq.heappush(heap, (new + ((hr + hc) + (sqrt2 - 2) * min(hr, hc)), new, nr, nc))
    return [(np.int64(0), np.int64(0)) for _ in range(0)]


def passable_cells(layout: OccupancyMap, radius: float = _TASK.agent_radius) -> np.ndarray:
    """bool (H, W): layout cells an agent of ``radius`` fits in (the same for every route in a layout)."""
    return ndimage.distance_transform_edt(layout.free) * layout.cell > radius


def route(
    layout: OccupancyMap,
    start: tuple[float, float],
    goal: tuple[float, float],
    radius: float = _TASK.agent_radius,
    passable: np.ndarray | None = None,
) -> np.ndarray:
    """World polyline (N, 2) of the A* route through the layout for an agent of ``radius``.

    ``passable`` is ``passable_cells(layout, radius)``, for callers that keep it per layout.
    Raises ValueError when start or goal is off the layout or no route exists.
    """
    passable = passable_cells(layout, radius) if passable is None else passable
    cells = []
    for name, point in (("start", start), ("goal", goal)):
        r, c = layout.to_cell(*point)
        if not (0 <= r < passable.shape[0] and 0 <= c < passable.shape[1]) or not layout.free[r, c]:
            raise ValueError(f"the episode's {name} {point} is not on the scene's free layout")
        if not passable[r, c]:
            # Hugging a wall: start from the nearest cell the body fits in.
            _, (rr, cc) = ndimage.distance_transform_edt(~passable, return_indices=True)
            r, c = int(rr[r, c]), int(cc[r, c])
        cells.append((r, c))
    path = astar(passable, cells[0], cells[1])
    if not path:
        raise ValueError(f"no route from {start} to {goal} through the layout")
    rows, cols = np.array(path).T
    xs, ys = layout.to_world(rows, cols)
    return np.stack([xs, ys], axis=1)
