"""The per-room rescaling of a high-abstraction sketch: world x and world y each warped by a monotone
piecewise-linear map whose knots sit on the rooms' wall lines.

Each interval between consecutive wall lines gets its own scale factor, so each room is drawn at its
own scale (people misjudge rooms one by one, not the whole plan at once), while the order of every
wall along each axis is kept: rooms that touch still touch, doors stay where they were along their
walls, and a point inside a room stays inside it. Axis-aligned segments stay straight; other segments
bend at the knots they cross (``AxisWarp.densify`` adds those points).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AxisMap:
    """A monotone piecewise-linear map of one coordinate, extended linearly past its end knots."""

    knots: tuple[float, ...]
    """Increasing world coordinates of the breakpoints, at least two."""
    values: tuple[float, ...]
    """Their images, increasing."""

    def __post_init__(self) -> None:
        k, v = np.asarray(self.knots), np.asarray(self.values)
        if len(k) < 2 or k.shape != v.shape or np.any(np.diff(k) <= 0) or np.any(np.diff(v) <= 0):
            raise ValueError(
                f"AxisMap needs two or more increasing knots and values, got {self.knots} -> {self.values}"
            )

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """The images of the coordinates ``x``."""
        k, v = np.asarray(self.knots), np.asarray(self.values)
        x = np.asarray(x, dtype=np.float64)
        y = np.interp(x, k, v)
        below, above = x < k[0], x > k[-1]
        y = np.where(below, v[0] + (x - k[0]) * (v[1] - v[0]) / (k[1] - k[0]), y)
        return np.where(above, v[-1] + (x - k[-1]) * (v[-1] - v[-2]) / (k[-1] - k[-2]), y)

    def slope(self, x: float, forward: bool) -> float:
        """The map's slope just after ``x`` (``forward``) or just before it."""
        k = np.asarray(self.knots)
        i = int(np.searchsorted(k, x, side="right" if forward else "left")) - 1
        i = min(max(i, 0), len(k) - 2)
        return (self.values[i + 1] - self.values[i]) / (self.knots[i + 1] - self.knots[i])


@dataclass(frozen=True)
class AxisWarp:
    """World points to warped world points (metres): x and y each through their own ``AxisMap``."""

    x: AxisMap
    y: AxisMap

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) world points to (N, 2) warped points."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        return np.stack([self.x(p[:, 0]), self.y(p[:, 1])], axis=1)

    def direction(self, origin: tuple[float, float], yaw: float) -> tuple[tuple[float, float], float]:
        """(warped origin, warped yaw) of a heading ``yaw`` at ``origin``: its direction just after leaving it."""
        cos, sin = math.cos(yaw), math.sin(yaw)
        sx = self.x.slope(origin[0], forward=cos >= 0)
        sy = self.y.slope(origin[1], forward=sin >= 0)
        o = self(np.array([origin]))[0]
        return (float(o[0]), float(o[1])), math.atan2(sy * sin, sx * cos)

    def densify(self, points: np.ndarray, closed: bool = False) -> np.ndarray:
        """The polyline ``points`` (world) with a point added wherever a segment crosses a knot, so that the
        warped polyline is the polyline's exact image."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        ends = np.concatenate([p, p[:1]]) if closed else p
        out = [ends[:1]]
        kx, ky = np.asarray(self.x.knots), np.asarray(self.y.knots)
        for a, b in zip(ends[:-1], ends[1:]):
            ts = [_crossings(a[0], b[0], kx), _crossings(a[1], b[1], ky)]
            t = np.unique(np.concatenate(ts + [[1.0]]))
            out.append(a + t[:, None] * (b - a))
        dense = np.concatenate(out)
        return dense[:-1] if closed else dense


def _crossings(a: float, b: float, knots: np.ndarray) -> np.ndarray:
    """Parameters t in (0, 1) where a + t (b - a) passes a knot."""
    lo, hi = min(a, b), max(a, b)
    inside = knots[(knots > lo) & (knots < hi)]
    return (inside - a) / (b - a) if len(inside) else np.zeros(0)


def wall_lines(polygons: list[np.ndarray], axis_tolerance_degrees: float) -> tuple[list[float], list[float]]:
    """(x, y) coordinates of the polygons' wall lines: the vertical and horizontal edges' positions, and a
    polygon's bounding-box sides where it has edges along neither axis."""
    tol = math.sin(math.radians(axis_tolerance_degrees))
    xs: list[float] = []
    ys: list[float] = []
    for poly in polygons:
        p = np.asarray(poly, dtype=np.float64)
        oblique = False
        for a, b in zip(p, np.roll(p, -1, axis=0)):
            dx, dy = b - a
            length = math.hypot(dx, dy)
            if length < 1e-9:
                continue
            if abs(dx) <= tol * length:
                xs.append(float(a[0] + b[0]) / 2)
            elif abs(dy) <= tol * length:
                ys.append(float(a[1] + b[1]) / 2)
            else:
                oblique = True
        if oblique:
            (x0, y0), (x1, y1) = p.min(axis=0), p.max(axis=0)
            xs += [float(x0), float(x1)]
            ys += [float(y0), float(y1)]
    return xs, ys


def merged_knots(lines: list[float], merge: float) -> np.ndarray:
    """Sorted knots: runs of lines each closer than ``merge`` to the next become one knot, at their mean."""
    v = np.sort(np.asarray(lines, dtype=np.float64))
    groups = np.split(v, np.flatnonzero(np.diff(v) >= merge) + 1)
    return np.array([g.mean() for g in groups if len(g)])


def room_scale_warp(
    polygons: list[np.ndarray],
    bounds: tuple[float, float, float, float],
    rng: np.random.Generator,
    factors: tuple[float, float],
    merge: float,
    axis_tolerance_degrees: float,
) -> AxisWarp:
    """A warp that rescales every interval between consecutive wall lines of ``polygons`` by its own factor,
    drawn log-uniformly from ``factors``; the crop ``bounds`` are knots too, and the warp keeps their span."""
    xmin, ymin, xmax, ymax = bounds
    xs, ys = wall_lines(polygons, axis_tolerance_degrees)
    maps = []
    for lines, lo, hi in ((xs, xmin, xmax), (ys, ymin, ymax)):
        knots = merged_knots([lo, hi, *(v for v in lines if lo < v < hi)], merge)
        widths = np.diff(knots)
        scaled = widths * np.exp(rng.uniform(math.log(factors[0]), math.log(factors[1]), size=len(widths)))
        scaled *= widths.sum() / scaled.sum()
        values = knots[0] + np.concatenate([[0.0], np.cumsum(scaled)])
        maps.append(AxisMap(tuple(float(k) for k in knots), tuple(float(v) for v in values)))
    return AxisWarp(*maps)
