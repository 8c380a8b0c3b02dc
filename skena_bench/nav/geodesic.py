"""Geodesic distances on the navigability grid, by fast marching (scikit-fmm)."""

from __future__ import annotations

import hashlib
import math
from collections import OrderedDict

import numpy as np
import skfmm
from scipy import ndimage

from skena_bench.scenes.grid import NavGrid

UNREACHABLE = math.inf


class GeodesicField:
    """Geodesic distance from every navigable cell to one goal point, metres.

    The zero level set is a small circle around the goal and fast marching
    (second order) propagates from it, so on open floor the field equals the
    Euclidean distance to well under 1 %. Cells cut off from the goal hold
    ``inf``.
    """

    def __init__(self, grid: NavGrid, goal: tuple[float, float]):
        self.grid = grid
        self.goal = (float(goal[0]), float(goal[1]))
        row, col = grid.to_cell(*self.goal)
        if not grid.in_bounds(row, col) or not grid.navigable[row, col]:
            raise ValueError(f"goal {self.goal} is not on navigable floor; pick a goal the agent can stand on")
        cx, cy = grid.to_world(np.arange(grid.shape[0]), np.arange(grid.shape[1]))
        euclid = np.hypot(cx[None, :] - self.goal[0], cy[:, None] - self.goal[1])
        seed_radius = 1.5 * grid.cell
        phi = np.ma.MaskedArray(euclid - seed_radius, mask=~grid.navigable)
        dist = skfmm.distance(phi, dx=grid.cell, order=2)
        field = np.where(np.ma.getmaskarray(dist), UNREACHABLE, np.ma.getdata(dist) + seed_radius)
        # Inside the seed circle fast marching reports distance to the circle; use the exact value.
        inner = euclid <= seed_radius
        field[inner & grid.navigable] = euclid[inner & grid.navigable]
        self.field = field
        # The fallback for off-grid points is the nearest cell that reaches the goal: the conservative
        # grid can cut off pockets the real body squeezes into, and those must not read as infinitely far.
        reachable = np.isfinite(field)
        if not reachable.any():
            raise ValueError(f"goal {self.goal} reaches no navigable cell")
        self._near_row, self._near_col = _nearest_reachable(grid, reachable)

    def distance(self, x: float, y: float) -> float:
        """Geodesic distance from (x, y) to the goal.

        Points on navigable cells are interpolated bilinearly from the navigable
        cell centres around them; points the grid's conservative erosion marks as
        not navigable (hugging a wall) take the nearest navigable cell's value plus
        the straight hop to it.
        """
        g = self.grid
        fx = (x - g.x0) / g.cell - 0.5
        fy = (y - g.y0) / g.cell - 0.5
        c0, r0 = int(math.floor(fx)), int(math.floor(fy))
        tx, ty = fx - c0, fy - r0
        total = weight = 0.0
        for dr, dc, w in ((0, 0, (1 - tx) * (1 - ty)), (0, 1, tx * (1 - ty)), (1, 0, (1 - tx) * ty), (1, 1, tx * ty)):
            r, c = r0 + dr, c0 + dc
            if w > 0 and g.in_bounds(r, c) and math.isfinite(self.field[r, c]):
                total += w * self.field[r, c]
                weight += w
        row, col = g.to_cell(x, y)
        if weight > 0.5 and g.in_bounds(row, col) and g.navigable[row, col]:
            return float(total / weight)
        row = min(max(row, 0), g.shape[0] - 1)
        col = min(max(col, 0), g.shape[1] - 1)
        nr, nc = int(self._near_row[row, col]), int(self._near_col[row, col])
        nx, ny = g.to_world(nr, nc)
        return float(self.field[nr, nc] + math.hypot(float(nx) - x, float(ny) - y))


def _nearest_reachable(grid: NavGrid, reachable: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the nearest reachable cell of every cell; kept per grid and reachable set.

    Every goal in one connected region of a grid has the same reachable set, so the feature
    transform (as costly as the fast marching itself) is done once per region, not once per goal.
    """
    key = ("nearest-reachable", hashlib.sha1(np.packbits(reachable).tobytes()).hexdigest())
    return grid.memo(key, lambda: tuple(ndimage.distance_transform_edt(~reachable, return_indices=True)[1]))


class GeodesicCache:
    """A small LRU of distance fields keyed by (grid, goal), so each goal is marched once."""

    def __init__(self, max_fields: int = 16):
        self.max_fields = max_fields
        self._fields: OrderedDict[tuple[int, float, float], GeodesicField] = OrderedDict()

    def field(self, grid: NavGrid, goal: tuple[float, float]) -> GeodesicField:
        """The distance field toward ``goal`` on ``grid``."""
        key = (id(grid), round(float(goal[0]), 6), round(float(goal[1]), 6))
        hit = self._fields.get(key)
        if hit is not None and hit.grid is grid:
            self._fields.move_to_end(key)
            return hit
        result = GeodesicField(grid, goal)
        self._fields[key] = result
        while len(self._fields) > self.max_fields:
            self._fields.popitem(last=False)
        return result


def geodesic_distance(grid: NavGrid, start: tuple[float, float], goal: tuple[float, float]) -> float:
    """Geodesic distance between two points on ``grid`` (marches a fresh field)."""
    return GeodesicField(grid, goal).distance(*start)


def shortest_path(field: GeodesicField, start: tuple[float, float], max_cells: int = 100_000) -> np.ndarray:
    """Cell-centre polyline (N, 2) from ``start`` down the distance field to the goal."""
    g = field.grid
    row, col = g.to_cell(*start)
    if not (g.in_bounds(row, col) and math.isfinite(field.field[row, col])):
        raise ValueError(f"start {start} cannot reach the goal {field.goal}")
    path = [(row, col)]
    neighbours = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]
    for _ in range(max_cells):
        best, best_d = None, field.field[row, col]
        for dr, dc in neighbours:
            r, c = row + dr, col + dc
            if g.in_bounds(r, c) and field.field[r, c] < best_d:
                best, best_d = (r, c), field.field[r, c]
        if best is None:
            break
        row, col = best
        path.append(best)
    rows, cols = np.array(path).T
    xs, ys = g.to_world(rows, cols)
    return np.stack([xs, ys], axis=1)
