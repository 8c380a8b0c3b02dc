"""Stage 2a: an A* route between start and goal on the layout."""

from __future__ import annotations

import heapq
import math

import numpy as np
from scipy import ndimage

from skena_bench.config import TaskConfig
from skena_bench.sketch.occupancy import OccupancyMap

_TASK = TaskConfig()
_SQRT2 = math.sqrt(2.0)
_MOVES = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0)] + [(dr, dc, _SQRT2) for dr in (-1, 1) for dc in (-1, 1)]


def astar(passable: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]]:
    """Shortest 8-connected cell path from ``start`` to ``goal`` (octile heuristic); [] if none."""
    rows, cols = passable.shape
    for name, (r, c) in (("start", start), ("goal", goal)):
        if not (0 <= r < rows and 0 <= c < cols and passable[r, c]):
            raise ValueError(f"A* {name} cell {(r, c)} is not passable")

    def h(r: int, c: int) -> float:
        dr, dc = abs(r - goal[0]), abs(c - goal[1])
        return (dr + dc) + (_SQRT2 - 2) * min(dr, dc)

    g = {start: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap = [(h(*start), 0.0, start)]
    closed = np.zeros_like(passable, dtype=bool)
    while heap:
        _, cost, node = heapq.heappop(heap)
        if node == goal:
            path = [node]
            while node in parent:
                node = parent[node]
                path.append(node)
            return path[::-1]
        r, c = node
        if closed[r, c]:
            continue
        closed[r, c] = True
        for dr, dc, step in _MOVES:
            nr, nc = r + dr, c + dc
            if not (0 <= nr < rows and 0 <= nc < cols) or not passable[nr, nc] or closed[nr, nc]:
                continue
            # No corner cutting: a diagonal needs both side cells passable.
            if dr and dc and not (passable[r + dr, c] and passable[r, c + dc]):
                continue
            new = cost + step
            if new < g.get((nr, nc), math.inf):
                g[(nr, nc)] = new
                parent[(nr, nc)] = node
                heapq.heappush(heap, (new + h(nr, nc), new, (nr, nc)))
    return []


def route(
    layout: OccupancyMap,
    start: tuple[float, float],
    goal: tuple[float, float],
    radius: float = _TASK.agent_radius,
) -> np.ndarray:
    """World polyline (N, 2) of the A* route through the layout for an agent of ``radius``.

    Raises ValueError when start or goal is off the layout or no route exists.
    """
    clearance = ndimage.distance_transform_edt(layout.free) * layout.cell
    passable = clearance > radius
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
