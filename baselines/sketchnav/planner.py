"""Planning on the fused map: what the agent saw, and the sketch's walls under the current best transform.

The planning grid pools the exploration map's 5 cm cells two by two (10 cm cells, same start frame and axes:
``skena_bench.nav.mapping``). A cell is impassable when an observed obstacle, or a bump (a forward move the world
refused), lies within the inflation radius of its centre. A cell under a sketch wall that the agent has not yet
seen free is passable but slow: the sketch may be drawn a little off, and what the agent sees overrules it.
Fast marching (scikit-fmm) from the goal gives every cell its travel time; the agent heads for the cell of a ring
around it with the smallest time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import skfmm
from scipy import ndimage


@dataclass(frozen=True)
class PlannerConfig:
    """The planning grid and its costs (chosen on train episodes: README)."""

    cell: float = 0.1
    """Planning cell, metres (two map cells)."""
    inflation: float = 0.2
    """Cells within this distance of an obstacle are impassable, metres (the agent's radius is 0.18 m)."""
    sketch_wall_speed: float = 0.03
    """Speed through a sketch wall not yet seen free, against 1 elsewhere (crossing 0.2 m of drawn wall costs
    like a detour of about 7 m)."""
    margin: float = 5.0
    """The planning window: the box around the agent, the start and the goal, widened by this, metres."""
    lookahead: float = 0.45
    """Radius of the ring of cells the agent chooses its heading from, metres."""


@dataclass(frozen=True, eq=False)
class Plan:
    """A travel-time field toward the goal over a window of the planning grid."""

    time: np.ndarray
    """float64 (h, w): travel time (metres at speed 1) to the goal; inf where blocked or cut off."""
    row0: int
    col0: int
    """Planning-grid cell of the window's top-left corner."""
    goal: tuple[float, float]
    """The goal the field was seeded at, start frame (moved to the nearest passable cell when it was blocked)."""


class Planner:
    """Fast marching over the fused map; one per agent slot, reused across episodes."""

    def __init__(self, map_size: int, map_cell: float, config: PlannerConfig | None = None):
        self.config = cfg = config or PlannerConfig()
        self.pool = max(1, int(round(cfg.cell / map_cell)))
        self.size = map_size // self.pool
        self.half = self.size / 2
        self._discs: dict[float, np.ndarray] = {}

    def disc(self, radius: float) -> np.ndarray:
        """The inflation kernel: planning cells whose centres lie within ``radius`` of the middle cell's."""
        if radius not in self._discs:
            c = self.config.cell
            r = int(math.ceil(radius / c))
            yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
            self._discs[radius] = ((xx * xx + yy * yy) * c * c <= radius * radius + 1e-9).astype(np.uint8)
        return self._discs[radius]

    # -- grid coordinates --------------------------------------------------------------------------------------
    def to_cell(self, x: float, y: float) -> tuple[int, int]:
        c = self.config.cell
        return int(math.floor(self.half - x / c)), int(math.floor(self.half - y / c))

    def to_point(self, row: np.ndarray, col: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = self.config.cell
        return (self.half - np.asarray(row) - 0.5) * c, (self.half - np.asarray(col) - 0.5) * c

    def pooled(self, mask: np.ndarray) -> np.ndarray:
        """A map channel pooled to planning cells (a planning cell holds it when any of its map cells does)."""
        p, n = self.pool, self.size
        if p == 1:
            return mask
        m = mask[: n * p, : n * p]
        out = m[::p, ::p].copy()
        for i in range(p):  # strided ORs: ten times faster than a reshape's any() on an 800 x 800 map
            for j in range(p):
                if i or j:
                    out |= m[i::p, j::p]
        return out

    # -- planning ---------------------------------------------------------------------------------------------
    def plan(
        self,
        obstacles: np.ndarray,
        free: np.ndarray,
        goal: tuple[float, float],
        points: list[tuple[float, float]],
        sketch_wall: callable,
        inflation: float | None = None,
    ) -> Plan | None:
        """The travel-time field to ``goal`` (start frame) over the window around ``points`` and the goal.

        ``obstacles`` and ``free`` are planning-grid bool masks (observed obstacles and bumps; cells seen free).
        ``sketch_wall(x, y) -> bool array`` says which start-frame points lie under a drawn wall. None when the
        goal's window holds no passable cell. ``inflation`` overrides the config's.
        """
        cfg = self.config
        rows, cols = zip(*(self.to_cell(*p) for p in [*points, goal]))
        m = int(math.ceil(cfg.margin / cfg.cell))
        r0, r1 = max(0, min(rows) - m), min(self.size, max(rows) + m + 1)
        c0, c1 = max(0, min(cols) - m), min(self.size, max(cols) + m + 1)
        if r1 - r0 < 3 or c1 - c0 < 3:
            return None
        obs = obstacles[r0:r1, c0:c1]
        blocked = cv2.dilate(obs.astype(np.uint8), self.disc(cfg.inflation if inflation is None else inflation))
        blocked = blocked.astype(bool)
        speed = np.ones(obs.shape)
        rr, cc = np.mgrid[r0:r1, c0:c1]
        x, y = self.to_point(rr, cc)
        drawn = sketch_wall(x, y) & ~free[r0:r1, c0:c1]
        speed[drawn] = cfg.sketch_wall_speed
        if blocked.all():
            return None
        gr, gc = self.to_cell(*goal)
        gr, gc = min(max(gr - r0, 0), r1 - r0 - 1), min(max(gc - c0, 0), c1 - c0 - 1)
        if blocked[gr, gc]:
            _, (ir, ic) = ndimage.distance_transform_edt(blocked, return_indices=True)
            gr, gc = int(ir[gr, gc]), int(ic[gr, gc])
        gx, gy = self.to_point(gr + r0, gc + c0)
        phi = np.hypot(x - gx, y - gy) - 0.6 * cfg.cell
        phi = np.ma.MaskedArray(phi, mask=blocked)
        try:
            t = skfmm.travel_time(phi, speed, dx=cfg.cell, order=1)
        except ValueError:  # the zero contour is masked away
            return None
        time = np.where(np.ma.getmaskarray(t), np.inf, np.ma.getdata(t))
        time[(phi.data < 0) & ~blocked] = 0.0
        return Plan(time=time, row0=r0, col0=c0, goal=(float(gx), float(gy)))

    def time_at(self, plan: Plan, x: float, y: float) -> float:
        """Travel time from start-frame (x, y): its cell's, or the smallest of its neighbours' when it is blocked."""
        r, c = self.to_cell(x, y)
        r, c = r - plan.row0, c - plan.col0
        h, w = plan.time.shape
        win = plan.time[max(0, r - 2) : max(0, r + 3), max(0, c - 2) : max(0, c + 3)]
        if 0 <= r < h and 0 <= c < w and math.isfinite(plan.time[r, c]):
            return float(plan.time[r, c])
        return float(win.min()) if win.size else math.inf

    def heading(self, plan: Plan, x: float, y: float) -> float | None:
        """The start-frame heading along the field's steepest descent from (x, y), or None when it has none.

        The descent walks cell to cell to the neighbour of smallest travel time (it never enters a blocked cell,
        whose time is infinite) for ``lookahead`` metres; the heading points at where it ends. From a blocked
        cell (the agent hugging a wall) it starts at the best cell within two cells.
        """
        t = plan.time
        h, w = t.shape
        r, c = self.to_cell(x, y)
        r, c = r - plan.row0, c - plan.col0
        if not (0 <= r < h and 0 <= c < w):
            return None
        if not math.isfinite(t[r, c]):
            r0, c0 = max(0, r - 2), max(0, c - 2)
            win = t[r0 : r + 3, c0 : c + 3]
            k = int(np.argmin(win))
            if not math.isfinite(win.flat[k]):
                return None
            r, c = r0 + k // win.shape[1], c0 + k % win.shape[1]
        sx, sy = x, y
        for _ in range(int(math.ceil(self.config.lookahead / self.config.cell)) + 2):
            r0, c0 = max(0, r - 1), max(0, c - 1)
            win = t[r0 : r + 2, c0 : c + 2]
            k = int(np.argmin(win))
            nr, nc = r0 + k // win.shape[1], c0 + k % win.shape[1]
            if win.flat[k] >= t[r, c]:
                break
            r, c = nr, nc
            tx, ty = self.to_point(r + plan.row0, c + plan.col0)
            if math.hypot(float(tx) - sx, float(ty) - sy) >= self.config.lookahead:
                break
        tx, ty = self.to_point(r + plan.row0, c + plan.col0)
        if math.hypot(float(tx) - sx, float(ty) - sy) < 0.5 * self.config.cell:
            return None
        return math.atan2(float(ty) - sy, float(tx) - sx)
