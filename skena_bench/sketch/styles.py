"""Stage 3: the two abstraction levels.

**Low**: the free floor of the kept rooms traced as polygons (``cv2.approxPolyDP``)
and drawn with clean, even lines: the geometry is kept.
**High**: the kept rooms' walls as a quick hand would draw them: free-hand Bezier
strokes over distorted proportions (each room at its own scale, ``warp.py``), gaps
at doorways though some doorways are drawn closed, collinear pieces of a wall
drawn as one line; furniture, small rooms and wall stubs shorter than a hand would
bother with are left out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from skena_bench.scenes.types import Room
from skena_bench.sketch.occupancy import OccupancyMap
from skena_bench.sketch.region import RouteRegion
from skena_bench.sketch.transform import CanvasTransform

INK = (30, 30, 30)


@dataclass(frozen=True)
class LowStyle:
    """Parameters of the low-abstraction (faithful polygon) drawing."""

    epsilon: float = 0.06
    """``approxPolyDP`` tolerance, metres: corners are kept, raster steps are not."""
    min_hole_area: float = 0.15
    """Obstacle outlines inside the floor smaller than this are not drawn, m^2."""
    line_px: float = 2.0
    """Line width at a 256-pixel canvas."""


@dataclass(frozen=True)
class HighStyle:
    """What a quick hand draws for the high-abstraction style, and what it leaves out."""

    min_wall: float = 0.3
    """Wall pieces shorter than this after merging (door jambs, stubs) are omitted, metres."""
    min_opening: float = 0.35
    """Openings narrower than this are always drawn closed, metres."""
    wall_probe: float = 0.1
    """A point on a room edge is wall when geometry lies within this distance across it, metres."""
    min_room_area: float = 2.5
    """Rooms smaller than this that hold neither the start nor the goal are left out, m^2."""
    door_closed: float = 0.25
    """Chance that a doorway the route does not pass through is drawn closed (the hand forgot it)."""
    route_door_closed: float = 0.08
    """Chance that a doorway the route passes through is drawn closed."""
    max_door: float = 1.6
    """Openings wider than this are open plan, never drawn closed, metres."""
    route_probe: float = 0.1
    """The route passes through an opening when it comes this close to the opening's line, metres (elsewhere
    it keeps an agent radius from the walls)."""
    merge_gap: float = 0.15
    """Collinear wall pieces whose ends are this close are one wall, drawn as one line, metres."""
    merge_offset: float = 0.06
    """Largest distance across between wall pieces that count as collinear, metres."""
    merge_angle_degrees: float = 3.0
    """Largest angle between wall pieces that count as collinear, degrees."""
    segment_px: tuple[float, float] = (220.0, 90.0)
    """Longest single stroke (px at 256) for the simplest and for the most complex layouts: fewer, longer
    strokes for simple layouts (the paper's stroke-count knob)."""
    complexity: tuple[int, int] = (8, 40)
    """Wall pieces of the simplest and of the most complex layouts; the longest stroke is interpolated between."""

    def __post_init__(self) -> None:
        for name in ("door_closed", "route_door_closed"):
            p = getattr(self, name)
            if not 0 <= p <= 1:
                raise ValueError(f"HighStyle.{name} must be a probability in [0, 1], got {p}")
        if not 0 < self.complexity[0] < self.complexity[1]:
            raise ValueError(f"HighStyle.complexity must be 0 < simplest < most complex, got {self.complexity}")
        if min(self.segment_px) <= 0:
            raise ValueError(f"HighStyle.segment_px must be positive, got {self.segment_px}")

    def stroke_length_px(self, pieces: int) -> float:
        """The longest single stroke (px at 256) for a layout of ``pieces`` wall pieces."""
        return float(np.interp(pieces, self.complexity, self.segment_px))


@dataclass(frozen=True, eq=False)
class HighWalls:
    """The walls of a high sketch before the hand's choices: wall pieces and doorways, world segments (2, 2)."""

    walls: tuple[np.ndarray, ...]
    """Wall pieces, each wall once (the first kept room to meet it draws it), doorways left out."""
    doors: tuple[np.ndarray, ...]
    """Doorways: the openings between two pieces of one wall, from jamb to jamb."""
    door_on_route: tuple[bool, ...]
    """Whether the route passes through each doorway."""


def free_polygons(region: RouteRegion, layout: OccupancyMap, style: LowStyle) -> list[np.ndarray]:
    """World polygons (each (N, 2)) outlining the region's free floor: the outer outline and obstacle holes."""
    mask = region.free.astype(np.uint8)
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    polygons = []
    eps = max(1.0, style.epsilon / layout.cell)
    for k, contour in enumerate(contours):
        is_hole = hierarchy is not None and hierarchy[0][k][3] >= 0
        if is_hole and cv2.contourArea(contour) * layout.cell**2 < style.min_hole_area:
            continue
        poly = cv2.approxPolyDP(contour, eps, closed=True)[:, 0, :].astype(np.float64)
        if len(poly) < 3:
            continue
        # Contour points are centres of the outermost free cells.
        xs, ys = layout.to_world(poly[:, 1], poly[:, 0])
        polygons.append(np.stack([xs, ys], axis=1))
    return polygons


def draw_low(canvas: np.ndarray, polygons: list[np.ndarray], transform: CanvasTransform, style: LowStyle) -> np.ndarray:
    """Draw the polygons with clean lines; returns the bool mask of inked pixels."""
    size = canvas.shape[0]
    width = max(1, int(round(style.line_px * size / 256)))
    ink = np.zeros(canvas.shape[:2], dtype=np.uint8)
    pts = [np.round(transform(p) * 16).astype(np.int32) for p in polygons]
    cv2.polylines(ink, pts, True, 255, width, lineType=cv2.LINE_AA, shift=4)
    alpha = ink.astype(np.float32)[..., None] / 255.0
    canvas[:] = np.round(canvas * (1 - alpha) + np.array(INK, dtype=np.float32) * alpha).astype(np.uint8)
    return ink > 64


def polygon_area(polygon: np.ndarray) -> float:
    """Area of a simple polygon (N, 2), m^2."""
    x, y = np.asarray(polygon, dtype=np.float64).T
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def drawn_rooms(
    region: RouteRegion, start: tuple[float, float], goal: tuple[float, float], style: HighStyle
) -> tuple[Room, ...]:
    """The region's rooms a quick hand draws: all but the small ones that hold neither start nor goal."""

    def holds_a_marker(poly: np.ndarray) -> bool:
        contour = poly.astype(np.float32)[:, None, :]
        return any(cv2.pointPolygonTest(contour, (float(x), float(y)), False) >= 0 for x, y in (start, goal))

    rooms = []
    for room in region.rooms:
        poly = np.asarray(room.polygon, dtype=np.float64)
        if polygon_area(poly) >= style.min_room_area or holds_a_marker(poly):
            rooms.append(room)
    return tuple(rooms)


def high_walls(rooms: tuple[Room, ...], layout: OccupancyMap, route: np.ndarray, style: HighStyle) -> HighWalls:
    """The rooms' walls along their polygon edges, with the doorways between wall pieces and whether ``route``
    (a world polyline) passes through each."""
    cell = layout.cell
    probes = np.arange(-style.wall_probe, style.wall_probe + 1e-9, cell / 2)
    h, w = layout.free.shape
    route_tree = cKDTree(np.asarray(route, dtype=np.float64))
    walls: list[np.ndarray] = []
    doors: list[np.ndarray] = []
    on_route: list[bool] = []
    earlier: list[np.ndarray] = []
    tree = None
    for room in rooms:
        poly = np.asarray(room.polygon, dtype=np.float64)
        room_samples = []
        for a, b in zip(poly, np.roll(poly, -1, axis=0)):
            length = float(np.hypot(*(b - a)))
            if length < 1e-6:
                continue
            n = max(2, int(math.ceil(length / (cell / 2))) + 1)
            t = np.linspace(0.0, 1.0, n)
            samples = a + t[:, None] * (b - a)
            normal = np.array([-(b - a)[1], (b - a)[0]]) / length
            across = samples[:, None, :] + probes[None, :, None] * normal[None, None, :]
            cols = np.floor((across[..., 0] - layout.x0) / cell).astype(int)
            rows = np.floor((across[..., 1] - layout.y0) / cell).astype(int)
            inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
            free = np.zeros(rows.shape, dtype=bool)
            free[inside] = layout.free[rows[inside], cols[inside]]
            is_wall = _close_small_gaps(~free.all(axis=1), int(style.min_opening / (length / (n - 1))))
            # An edge another kept room already met (a shared wall, or its doorway) is not drawn twice.
            seen = np.zeros(n, dtype=bool)
            if tree is not None:
                seen = np.isfinite(tree.query(samples, distance_upper_bound=style.wall_probe)[0])
            for i0, i1 in _runs(is_wall & ~seen):
                walls.append(np.array([samples[i0], samples[i1]]))
            for s, e in _runs(~is_wall):
                between_walls = s > 0 and e < n - 1
                if not between_walls or seen[s : e + 1].any() or (t[e + 1] - t[s - 1]) * length > style.max_door:
                    continue
                doors.append(np.array([samples[s - 1], samples[e + 1]]))
                on_route.append(bool(route_tree.query(samples[s : e + 1])[0].min() <= style.route_probe))
            room_samples.append(samples)
        earlier.extend(room_samples)
        tree = cKDTree(np.concatenate(earlier))
    return HighWalls(walls=tuple(walls), doors=tuple(doors), door_on_route=tuple(on_route))


def drawn_walls(walls: HighWalls, rng: np.random.Generator, style: HighStyle) -> list[np.ndarray]:
    """The wall lines a quick hand draws (world segments): some doorways drawn closed (fewer on the route),
    collinear pieces of one wall merged into one line, and what is still shorter than ``min_wall`` left out."""
    closed = [
        door
        for door, on_route in zip(walls.doors, walls.door_on_route)
        if rng.random() < (style.route_door_closed if on_route else style.door_closed)
    ]
    merged = merge_collinear([*walls.walls, *closed], style.merge_gap, style.merge_offset, style.merge_angle_degrees)
    return [seg for seg in merged if float(np.hypot(*(seg[1] - seg[0]))) >= style.min_wall]


def merge_collinear(segments: list[np.ndarray], gap: float, offset: float, angle_degrees: float) -> list[np.ndarray]:
    """Segments (each (2, 2)) with the collinear ones that overlap or nearly meet joined into one segment each.

    Two segments are collinear when they turn less than ``angle_degrees`` and each end of one lies within
    ``offset`` of the other's line; they are joined when the gap between them along the line is at most ``gap``.
    """
    segs = [np.asarray(s, dtype=np.float64) for s in segments]
    segs = [s for s in segs if np.hypot(*(s[1] - s[0])) > 1e-9]
    dirs = []
    for s in segs:
        u = (s[1] - s[0]) / np.hypot(*(s[1] - s[0]))
        dirs.append(-u if (u[0] < 0 or (u[0] == 0 and u[1] < 0)) else u)
    parent = list(range(len(segs)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    cos_tol = math.cos(math.radians(angle_degrees))
    for i in range(len(segs)):
        u, normal = dirs[i], np.array([-dirs[i][1], dirs[i][0]])
        lo_i, hi_i = sorted(segs[i] @ u)
        for j in range(i + 1, len(segs)):
            if abs(float(u @ dirs[j])) < cos_tol or np.abs((segs[j] - segs[i][0]) @ normal).max() > offset:
                continue
            lo_j, hi_j = sorted(segs[j] @ u)
            if max(lo_i, lo_j) - min(hi_i, hi_j) <= gap:
                parent[root(j)] = root(i)
    groups: dict[int, list[int]] = {}
    for i in range(len(segs)):
        groups.setdefault(root(i), []).append(i)
    merged = []
    for members in groups.values():
        lengths = np.array([np.hypot(*(segs[k][1] - segs[k][0])) for k in members])
        u = dirs[members[int(np.argmax(lengths))]]
        normal = np.array([-u[1], u[0]])
        pts = np.concatenate([segs[k] for k in members])
        along = pts @ u
        across = float(np.average([segs[k].mean(axis=0) @ normal for k in members], weights=lengths))
        merged.append(np.array([along.min() * u + across * normal, along.max() * u + across * normal]))
    return merged


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of every run of True."""
    idx = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return [(int(s), int(e) - 1) for s, e in zip(idx[::2], idx[1::2])]


def _close_small_gaps(mask: np.ndarray, max_gap: int) -> np.ndarray:
    """Fill runs of False shorter than ``max_gap`` that lie between two runs of True."""
    out = mask.copy()
    runs = _runs(~mask)
    for s, e in runs:
        if s > 0 and e < len(mask) - 1 and e - s + 1 < max_gap:
            out[s : e + 1] = True
    return out
