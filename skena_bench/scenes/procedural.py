"""Procedural multi-room apartments from a seed.

The recipe, top to bottom: pick a footprint and a room count, cut the footprint
into rectangular rooms (a corridor with rooms along it, or a binary space
partition), maybe drop a corner room for an L-shaped plan, name the rooms,
connect them with doorways along a random spanning tree plus a few loops, build
the walls as coloured half-thickness boxes on each room's side, then furnish
each room with solid blocks while keeping every doorway reachable.
Every random draw comes from one ``numpy`` generator seeded with the scene seed,
so the same seed gives the same scene (and the same ``content_hash``) anywhere.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from skena_bench.config import TaskConfig
from skena_bench.scenes.types import Box, Color, Room, Scene

GENERATOR_VERSION = 1
_TASK = TaskConfig()
ROOM_TYPES = (
    "living room",
    "kitchen",
    "dining room",
    "bedroom",
    "bathroom",
    "study",
    "corridor",
)


@dataclass(frozen=True)
class ApartmentConfig:
    """Ranges every procedural apartment is drawn from (one place for all of them)."""

    rooms: tuple[int, int] = (4, 12)
    """Inclusive range of the number of rooms."""
    floor_area: tuple[float, float] = (60.0, 250.0)
    """Range of the total floor area, m^2."""
    area_per_room: tuple[float, float] = (11.0, 22.0)
    """Range of the mean room area used to size the footprint, m^2."""
    aspect: tuple[float, float] = (1.0, 1.7)
    """Range of the footprint's long/short side ratio."""
    min_room_side: float = 2.2
    """No room is narrower than this, metres."""
    door_width: tuple[float, float] = (0.8, 1.0)
    """Range of doorway clear widths, metres."""
    wall_thickness: float = 0.1
    """Full thickness of a wall, metres."""
    wall_height: tuple[float, float] = (2.5, 2.8)
    """Range of the ceiling height, metres."""
    corridor_probability: float = 0.6
    """Chance that an apartment of 5+ rooms is laid out along a corridor."""
    corridor_width: tuple[float, float] = (1.2, 1.6)
    """Range of corridor widths, metres."""
    notch_probability: float = 0.35
    """Chance of dropping a corner room to make an L-shaped plan."""
    loop_probability: float = 0.25
    """Chance of an extra doorway on each non-tree adjacency (never for bathrooms)."""
    furniture_fill: tuple[float, float] = (0.6, 1.0)
    """Range of the fraction of each room's furniture list that is attempted."""

    def __post_init__(self) -> None:
        lo, hi = self.rooms
        if not 2 <= lo <= hi:
            raise ValueError(f"rooms range {self.rooms} must satisfy 2 <= min <= max")
        if not 0 < self.floor_area[0] <= self.floor_area[1]:
            raise ValueError(f"floor_area range {self.floor_area} is invalid")
        narrowest = 2 * _TASK.agent_radius + 0.1
        if self.door_width[0] < narrowest:
            raise ValueError(f"doors narrower than {narrowest:g} m would block a {_TASK.agent_radius} m-radius agent")


# (label, length along the wall, depth, height, free_standing); ranges are (lo, hi).
# Heights below the camera (TaskConfig.camera.height) stay under it, those above it are seen as walls.
_Furniture = tuple[str, tuple[float, float], tuple[float, float], tuple[float, float], bool]
FURNITURE: dict[str, tuple[_Furniture, ...]] = {
    "living room": (
        ("sofa", (1.8, 2.4), (0.85, 0.95), (0.7, 0.82), False),
        ("bookshelf", (0.8, 1.6), (0.3, 0.4), (1.8, 2.1), False),
        ("tv stand", (1.2, 1.8), (0.4, 0.5), (0.45, 0.6), False),
        ("coffee table", (0.9, 1.2), (0.5, 0.7), (0.38, 0.46), True),
        ("armchair", (0.75, 0.9), (0.75, 0.9), (0.75, 0.85), False),
        ("plant", (0.35, 0.5), (0.35, 0.5), (1.1, 1.6), False),
    ),
    "kitchen": (
        ("counter", (1.8, 3.0), (0.6, 0.65), (0.84, 0.86), False),
        ("fridge", (0.6, 0.75), (0.65, 0.75), (1.75, 2.0), False),
        ("tall cabinet", (0.5, 0.9), (0.55, 0.6), (2.0, 2.2), False),
        ("kitchen table", (0.9, 1.3), (0.7, 0.9), (0.72, 0.76), True),
    ),
    "dining room": (
        ("dining table", (1.4, 2.0), (0.8, 1.0), (0.72, 0.76), True),
        ("sideboard", (1.2, 1.8), (0.4, 0.5), (0.8, 0.86), False),
        ("display cabinet", (0.8, 1.2), (0.4, 0.45), (1.8, 2.0), False),
    ),
    "bedroom": (
        ("bed", (1.4, 1.8), (1.95, 2.1), (0.45, 0.6), False),
        ("wardrobe", (1.0, 2.0), (0.55, 0.65), (1.9, 2.2), False),
        ("nightstand", (0.4, 0.5), (0.35, 0.45), (0.5, 0.6), False),
        ("desk", (1.0, 1.4), (0.55, 0.7), (0.72, 0.76), False),
        ("dresser", (0.8, 1.2), (0.45, 0.5), (0.8, 0.86), False),
    ),
    "bathroom": (
        ("bathtub", (1.5, 1.7), (0.7, 0.75), (0.5, 0.6), False),
        ("sink cabinet", (0.6, 0.9), (0.45, 0.5), (0.82, 0.86), False),
        ("toilet", (0.38, 0.42), (0.6, 0.7), (0.4, 0.45), False),
        ("tall cabinet", (0.35, 0.45), (0.3, 0.35), (1.7, 1.9), False),
    ),
    "study": (
        ("desk", (1.2, 1.6), (0.6, 0.75), (0.72, 0.76), False),
        ("bookshelf", (0.8, 1.8), (0.3, 0.4), (1.8, 2.2), False),
        ("filing cabinet", (0.4, 0.5), (0.5, 0.6), (0.7, 0.8), False),
        ("armchair", (0.75, 0.9), (0.75, 0.9), (0.75, 0.85), False),
    ),
    "corridor": (
        ("shoe cabinet", (0.8, 1.2), (0.3, 0.35), (1.0, 1.3), False),
        ("coat stand", (0.35, 0.45), (0.35, 0.45), (1.7, 1.9), False),
    ),
}

_FLOOR_COLORS: dict[str, tuple[Color, ...]] = {
    "wood": ((0.62, 0.45, 0.30), (0.72, 0.56, 0.40), (0.52, 0.38, 0.26), (0.80, 0.68, 0.52)),
    "tile": ((0.82, 0.82, 0.80), (0.70, 0.74, 0.76), (0.88, 0.86, 0.80), (0.60, 0.62, 0.64)),
}
_WALL_COLORS: tuple[Color, ...] = (
    (0.92, 0.90, 0.85),
    (0.85, 0.89, 0.92),
    (0.92, 0.86, 0.80),
    (0.86, 0.91, 0.84),
    (0.95, 0.95, 0.95),
    (0.90, 0.84, 0.88),
)
_FURNITURE_COLORS: tuple[Color, ...] = (
    (0.35, 0.25, 0.18),
    (0.55, 0.40, 0.28),
    (0.25, 0.30, 0.40),
    (0.60, 0.20, 0.20),
    (0.30, 0.45, 0.30),
    (0.80, 0.80, 0.78),
    (0.20, 0.20, 0.22),
)
_EXTERIOR_COLOR: Color = (0.55, 0.55, 0.55)


@dataclass(frozen=True)
class _Rect:
    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def w(self) -> float:
        return self.x1 - self.x0

    @property
    def h(self) -> float:
        return self.y1 - self.y0

    @property
    def area(self) -> float:
        return self.w * self.h


@dataclass(frozen=True)
class _Door:
    """A doorway on a wall line: ``axis`` 'x' means a vertical wall line x=coord."""

    rooms: tuple[int, int]
    axis: str
    coord: float
    lo: float
    hi: float

    @property
    def center(self) -> tuple[float, float]:
        mid = (self.lo + self.hi) / 2
        return (self.coord, mid) if self.axis == "x" else (mid, self.coord)


def _snap(value: float, step: float = 0.05) -> float:
    return round(round(value / step) * step, 6)


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


def _split_lengths(rng: np.random.Generator, total: float, parts: int, minimum: float) -> list[float]:
    """Cut ``total`` into ``parts`` random lengths, each at least ``minimum``, snapped to 5 cm."""
    spare = total - parts * minimum
    weights = rng.dirichlet(np.full(parts, 2.0))
    cuts = np.cumsum(minimum + spare * weights)[:-1]
    edges = [0.0, *[_snap(c) for c in cuts], total]
    return [edges[i + 1] - edges[i] for i in range(parts)]


def _corridor_layout(rng: np.random.Generator, w: float, h: float, n: int, cfg: ApartmentConfig):
    """A corridor along the long (x) side with rooms on both sides; index 0 is the corridor."""
    cw = _snap(_uniform(rng, cfg.corridor_width))
    side_min = cfg.min_room_side
    y_c = _snap(rng.uniform(side_min, h - cw - side_min))
    sides = [(0.0, y_c), (y_c + cw, h)]
    rects = [_Rect(0.0, y_c, w, y_c + cw)]
    remaining = n - 1
    share = sides[0][1] - sides[0][0]
    n_low = int(np.clip(round(remaining * share / (h - cw)), 1, remaining - 1))
    for (ya, yb), count in zip(sides, (n_low, remaining - n_low), strict=True):
        count = max(1, min(count, int(w // side_min)))
        depth = yb - ya
        x = 0.0
        for length in _split_lengths(rng, w, count, side_min):
            # Deep strips usually hold a second room behind the one on the corridor.
            if depth >= 2 * side_min + 0.5 and rng.random() < 0.7 and len(rects) < cfg.rooms[1]:
                cut = _snap(rng.uniform(side_min, depth - side_min))
                corridor_above = ya == 0.0
                near = (yb - cut, yb) if corridor_above else (ya, ya + cut)
                far = (ya, yb - cut) if corridor_above else (ya + cut, yb)
                rects.append(_Rect(x, near[0], x + length, near[1]))
                rects.append(_Rect(x, far[0], x + length, far[1]))
            else:
                rects.append(_Rect(x, ya, x + length, yb))
            x += length
    return rects


def _bsp_layout(rng: np.random.Generator, w: float, h: float, n: int, cfg: ApartmentConfig):
    """Split the largest splittable rectangle along its long side until there are ``n`` rooms."""
    rects = [_Rect(0.0, 0.0, w, h)]
    m = cfg.min_room_side
    while len(rects) < n:
        order = sorted(range(len(rects)), key=lambda i: -rects[i].area)
        for i in order:
            r = rects[i]
            long_is_x = r.w >= r.h
            span = r.w if long_is_x else r.h
            if span < 2 * m:
                continue
            cut = _snap(rng.uniform(max(m, 0.35 * span), min(span - m, 0.65 * span)))
            if long_is_x:
                parts = [_Rect(r.x0, r.y0, r.x0 + cut, r.y1), _Rect(r.x0 + cut, r.y0, r.x1, r.y1)]
            else:
                parts = [_Rect(r.x0, r.y0, r.x1, r.y0 + cut), _Rect(r.x0, r.y0 + cut, r.x1, r.y1)]
            rects[i : i + 1] = parts
            break
        else:
            break
    return rects


def _shared_edge(a: _Rect, b: _Rect) -> tuple[str, float, float, float] | None:
    """(axis, coord, lo, hi) of the wall segment two rectangles share, if any."""
    eps = 1e-6
    for ax, bx in ((a.x1, b.x0), (a.x0, b.x1)):
        if abs(ax - bx) < eps:
            lo, hi = max(a.y0, b.y0), min(a.y1, b.y1)
            if hi - lo > eps:
                return "x", ax, lo, hi
    for ay, by in ((a.y1, b.y0), (a.y0, b.y1)):
        if abs(ay - by) < eps:
            lo, hi = max(a.x0, b.x0), min(a.x1, b.x1)
            if hi - lo > eps:
                return "y", ay, lo, hi
    return None


def _adjacency(rects: list[_Rect], min_span: float) -> dict[tuple[int, int], tuple[str, float, float, float]]:
    adj = {}
    for i in range(len(rects)):
        for j in range(i + 1, len(rects)):
            edge = _shared_edge(rects[i], rects[j])
            if edge is not None and edge[3] - edge[2] >= min_span:
                adj[(i, j)] = edge
    return adj


def _find(parent: list[int], a: int) -> int:
    """Union-find root of ``a`` (with path halving)."""
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


def _connected(n: int, edges) -> bool:
    parent = list(range(n))
    for i, j in edges:
        parent[_find(parent, i)] = _find(parent, j)
    return len({_find(parent, i) for i in range(n)}) == 1


def _drop_corner_room(rng: np.random.Generator, rects: list[_Rect], keep: set[int], min_span: float):
    """Remove one room touching a footprint corner if the rest stays connected; returns the new list."""
    xs0, ys0 = min(r.x0 for r in rects), min(r.y0 for r in rects)
    xs1, ys1 = max(r.x1 for r in rects), max(r.y1 for r in rects)
    corners = [
        i
        for i, r in enumerate(rects)
        if i not in keep and (r.x0 in (xs0,) or r.x1 in (xs1,)) and (r.y0 in (ys0,) or r.y1 in (ys1,))
    ]
    for i in rng.permutation(corners):
        rest = [r for k, r in enumerate(rects) if k != i]
        if _connected(len(rest), _adjacency(rest, min_span)):
            return rest
    return rects


def _assign_types(rng: np.random.Generator, rects: list[_Rect], corridor: bool) -> list[str]:
    n = len(rects)
    types = ["bedroom"] * n
    order = [i for i in sorted(range(n), key=lambda i: -rects[i].area) if not (corridor and i == 0)]
    if corridor:
        types[0] = "corridor"
    types[order[0]] = "living room"
    types[order[1]] = "kitchen"
    bathrooms = 1 if len(order) < 7 else 2
    for i in order[-bathrooms:]:
        if types[i] == "bedroom":
            types[i] = "bathroom"
    middle = [i for i in order[2:] if types[i] == "bedroom"]
    if len(order) >= 7 and middle:
        types[middle.pop(0)] = "dining room"
    if len(order) >= 6 and middle:
        types[middle.pop(int(rng.integers(len(middle))))] = "study"
    return types


def _door_graph(rng: np.random.Generator, adj, types: list[str], cfg: ApartmentConfig) -> list[tuple[int, int]]:
    """A random spanning tree favouring hubs (corridor, living room), plus some loops."""
    hubs = {"corridor": 0.0, "living room": 0.5}

    def weight(i: int, j: int) -> float:
        w = float(rng.random())
        w += min(hubs.get(types[i], 2.0), hubs.get(types[j], 2.0))
        if "bathroom" in (types[i], types[j]):
            w += 3.0
        return w

    edges = sorted(adj, key=lambda e: weight(*e))
    n = len(types)
    parent = list(range(n))
    tree, extra = [], []
    for i, j in edges:
        a, b = _find(parent, i), _find(parent, j)
        if a != b:
            parent[a] = b
            tree.append((i, j))
        else:
            extra.append((i, j))
    for i, j in extra:
        if "bathroom" in (types[i], types[j]):
            continue
        p = 0.85 if "corridor" in (types[i], types[j]) else cfg.loop_probability
        if rng.random() < p:
            tree.append((i, j))
    return sorted(tree)


def _subtract(lo: float, hi: float, holes: list[tuple[float, float]]) -> list[tuple[float, float]]:
    pieces = [(lo, hi)]
    for a, b in sorted(holes):
        nxt = []
        for p0, p1 in pieces:
            if b <= p0 or a >= p1:
                nxt.append((p0, p1))
                continue
            if a > p0:
                nxt.append((p0, a))
            if b < p1:
                nxt.append((b, p1))
        pieces = nxt
    return [(a, b) for a, b in pieces if b - a > 1e-6]


Footprint = tuple[float, float, float, float]
"""(x0, y0, x1, y1) of a box seen from above, metres."""


def _wall_footprints(rects, doors: list[_Door], colors: list[Color], t: float) -> list[tuple[Footprint, Color]]:
    """Half-thickness wall pieces on each room's side of its edges, and grey outer halves outside."""
    half = t / 2
    pieces_out: list[tuple[Footprint, Color]] = []
    holes: dict[tuple[str, float], list[tuple[float, float]]] = {}
    for d in doors:
        holes.setdefault((d.axis, round(d.coord, 6)), []).append((d.lo, d.hi))
    for k, r in enumerate(rects):
        # (axis, coord, lo, hi, inward sign): left, right, bottom, top edges.
        for axis, coord, lo, hi, sign in (
            ("x", r.x0, r.y0, r.y1, +1),
            ("x", r.x1, r.y0, r.y1, -1),
            ("y", r.y0, r.x0, r.x1, +1),
            ("y", r.y1, r.x0, r.x1, -1),
        ):
            shared = []
            for m, other in enumerate(rects):
                edge = _shared_edge(r, other) if m != k else None
                if edge is not None and edge[0] == axis and abs(edge[1] - coord) < 1e-6:
                    shared.append((edge[2], edge[3]))
            door_holes = holes.get((axis, round(coord, 6)), [])
            for inward, color, pieces in (
                (True, colors[k], _subtract(lo, hi, door_holes)),
                (False, _EXTERIOR_COLOR, _subtract(lo, hi, shared)),
            ):
                a_off, b_off = (0.0, half * sign) if inward else (-half * sign, 0.0)
                n0, n1 = sorted((coord + a_off, coord + b_off))
                for p0, p1 in pieces:
                    if not inward:
                        p0, p1 = p0 - half, p1 + half
                    footprint = (n0, p0, n1, p1) if axis == "x" else (p0, n0, p1, n1)
                    pieces_out.append((footprint, color))
    return pieces_out


class _Furnisher:
    """Places furniture boxes one by one, keeping every doorway reachable at agent radius."""

    CELL = 0.1
    RADIUS = _TASK.agent_radius + 0.03

    def __init__(self, rects: list[_Rect], walls: list[Footprint], doors: list[_Door]):
        self.rects, self.doors = rects, doors
        xs0, ys0 = min(r.x0 for r in rects), min(r.y0 for r in rects)
        xs1, ys1 = max(r.x1 for r in rects), max(r.y1 for r in rects)
        self.x0, self.y0 = xs0 - 0.5, ys0 - 0.5
        self.shape = (int(math.ceil((ys1 - ys0 + 1) / self.CELL)), int(math.ceil((xs1 - xs0 + 1) / self.CELL)))
        self.blocked = np.ones(self.shape, dtype=bool)
        for r in rects:
            self.blocked[self._slices(r.x0, r.y0, r.x1, r.y1)] = False
        for footprint in walls:
            self._paint(footprint)
        self.door_cells = [self._cell(*d.center) for d in doors]
        self.room_cells = [(self._slices(r.x0, r.y0, r.x1, r.y1), r.area / self.CELL**2) for r in rects]
        self.placed: list[Box] = []

    def _cell(self, x: float, y: float) -> tuple[int, int]:
        return int((y - self.y0) / self.CELL), int((x - self.x0) / self.CELL)

    def _slices(self, x0: float, y0: float, x1: float, y1: float) -> tuple[slice, slice]:
        c = self.CELL
        return (
            slice(max(0, int(math.floor((y0 - self.y0) / c))), int(math.ceil((y1 - self.y0) / c))),
            slice(max(0, int(math.floor((x0 - self.x0) / c))), int(math.ceil((x1 - self.x0) / c))),
        )

    def _paint(self, footprint: Footprint, grid: np.ndarray | None = None) -> None:
        (self.blocked if grid is None else grid)[self._slices(*footprint)] = True

    def _traversable(self, grid: np.ndarray) -> bool:
        free = ndimage.distance_transform_edt(~grid) * self.CELL - self.CELL * 0.71 >= self.RADIUS
        labels, _ = ndimage.label(free)
        door_labels = {int(labels[c]) for c in self.door_cells}
        if len(door_labels) != 1 or 0 in door_labels:
            return False
        (main,) = door_labels
        reach = labels == main
        # Every room keeps a good share of its floor reachable.
        return all(reach[sl].sum() >= 0.3 * cells for sl, cells in self.room_cells)

    def _clear_of_doors(self, b: Box) -> bool:
        for d in self.doors:
            cx, cy = d.center
            half_w = (d.hi - d.lo) / 2 + 0.25
            reach = 1.0
            zx, zy = (reach, half_w) if d.axis == "x" else (half_w, reach)
            if b.x0 < cx + zx and b.x1 > cx - zx and b.y0 < cy + zy and b.y1 > cy - zy:
                return False
        return True

    def try_place(self, b: Box) -> bool:
        if not self._clear_of_doors(b):
            return False
        for other in self.placed:
            if b.x0 < other.x1 + 0.05 and b.x1 > other.x0 - 0.05 and b.y0 < other.y1 + 0.05 and b.y1 > other.y0 - 0.05:
                return False
        trial = self.blocked.copy()
        self._paint((b.x0, b.y0, b.x1, b.y1), trial)
        if not self._traversable(trial):
            return False
        self.blocked = trial
        self.placed.append(b)
        return True


def _furnish(rng, rects, types, walls: list[Footprint], doors, cfg: ApartmentConfig) -> list[Box]:
    furnisher = _Furnisher(rects, walls, doors)
    inset = cfg.wall_thickness / 2 + 0.02
    for k in rng.permutation(len(rects)):
        r = rects[int(k)]
        catalogue = FURNITURE[types[int(k)]]
        fill = _uniform(rng, cfg.furniture_fill)
        for label, length_r, depth_r, height_r, free_standing in catalogue:
            if rng.random() > fill:
                continue
            length, depth = _snap(_uniform(rng, length_r)), _snap(_uniform(rng, depth_r))
            height = round(_uniform(rng, height_r), 3)
            color = _FURNITURE_COLORS[int(rng.integers(len(_FURNITURE_COLORS)))]
            for _attempt in range(8):
                if free_standing:
                    w, d = (length, depth) if rng.random() < 0.5 else (depth, length)
                    margin = 0.8
                    if r.w < w + 2 * margin or r.h < d + 2 * margin:
                        break
                    # max() guards the exact-fit case against float round-off in the bounds.
                    x = _snap(rng.uniform(r.x0 + margin, max(r.x0 + margin, r.x1 - margin - w)))
                    y = _snap(rng.uniform(r.y0 + margin, max(r.y0 + margin, r.y1 - margin - d)))
                    box = (x, y, x + w, y + d)
                else:
                    side = int(rng.integers(4))
                    along = r.w if side in (0, 1) else r.h
                    if along < length + 2 * inset:
                        continue
                    s = _snap(rng.uniform(inset, along - inset - length))
                    if side == 0:  # against the bottom wall
                        box = (r.x0 + s, r.y0 + inset, r.x0 + s + length, r.y0 + inset + depth)
                    elif side == 1:  # top wall
                        box = (r.x0 + s, r.y1 - inset - depth, r.x0 + s + length, r.y1 - inset)
                    elif side == 2:  # left wall
                        box = (r.x0 + inset, r.y0 + s, r.x0 + inset + depth, r.y0 + s + length)
                    else:  # right wall
                        box = (r.x1 - inset - depth, r.y0 + s, r.x1 - inset, r.y0 + s + length)
                x0, y0, x1, y1 = (round(v, 6) for v in box)
                if x0 < r.x0 or y0 < r.y0 or x1 > r.x1 or y1 > r.y1:
                    continue
                if furnisher.try_place(Box(x0, y0, 0.0, x1, y1, height, color=color, label=label)):
                    break
    return furnisher.placed


def _room_colors(rng: np.random.Generator, types: list[str]) -> tuple[list[Color], list[Color]]:
    floors, walls = [], []
    for t in types:
        family = "tile" if t in ("kitchen", "bathroom") else "wood"
        palette = _FLOOR_COLORS[family]
        floors.append(palette[int(rng.integers(len(palette)))])
        walls.append(_WALL_COLORS[int(rng.integers(len(_WALL_COLORS)))])
    return floors, walls


def generate_apartment(seed: int, config: ApartmentConfig | None = None) -> Scene:
    """The procedural apartment for ``seed``: same seed and config, same scene, on any machine."""
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"scene seed must be a non-negative integer, got {seed!r}")
    cfg = config or ApartmentConfig()
    rng = np.random.default_rng([int(seed), GENERATOR_VERSION])
    for _attempt in range(50):
        scene = _try_generate(rng, int(seed), cfg)
        if scene is not None:
            return scene
    raise RuntimeError(f"could not generate a valid apartment for seed {seed} with {cfg}")


@functools.lru_cache(maxsize=16)
def cached_apartment(seed: int) -> Scene:
    """``generate_apartment(seed)`` with the default config, kept in a per-process LRU (scenes are immutable)."""
    return generate_apartment(seed)


def _try_generate(rng: np.random.Generator, seed: int, cfg: ApartmentConfig) -> Scene | None:
    n = int(rng.integers(cfg.rooms[0], cfg.rooms[1] + 1))
    area = float(np.clip(n * _uniform(rng, cfg.area_per_room), *cfg.floor_area))
    aspect = _uniform(rng, cfg.aspect)
    w = _snap(math.sqrt(area * aspect), 0.1)
    h = _snap(area / w, 0.1)
    corridor = n >= 5 and rng.random() < cfg.corridor_probability and h >= 2 * cfg.min_room_side + cfg.corridor_width[1]
    rects = _corridor_layout(rng, w, h, n, cfg) if corridor else _bsp_layout(rng, w, h, n, cfg)
    min_span = cfg.door_width[1] + 0.6
    if len(rects) > cfg.rooms[0] and rng.random() < cfg.notch_probability:
        rects = _drop_corner_room(rng, rects, {0} if corridor else set(), min_span)
    total = sum(r.area for r in rects)
    if not (cfg.rooms[0] <= len(rects) <= cfg.rooms[1]) or not (cfg.floor_area[0] <= total <= cfg.floor_area[1]):
        return None
    adj = _adjacency(rects, min_span)
    if not _connected(len(rects), adj):
        return None
    types = _assign_types(rng, rects, corridor)
    doors = []
    for i, j in _door_graph(rng, adj, types, cfg):
        axis, coord, lo, hi = adj[(i, j)]
        width = _snap(_uniform(rng, cfg.door_width))
        margin = 0.3
        start = _snap(rng.uniform(lo + margin, hi - margin - width))
        doors.append(_Door((i, j), axis, coord, start, round(start + width, 6)))
    floor_colors, wall_colors = _room_colors(rng, types)
    height = round(_uniform(rng, cfg.wall_height), 2)
    pieces = _wall_footprints(rects, doors, wall_colors, cfg.wall_thickness)
    walls = [Box(x0, y0, 0.0, x1, y1, height, color=color, label="wall") for (x0, y0, x1, y1), color in pieces]
    # The furnisher plans on the unrounded footprints (Box rounds its corners to 1e-6): its coarse
    # grid decided where furniture went in every scene of this GENERATOR_VERSION, and planning on
    # the rounded walls would move furniture in some seeds (proc-00041) and change their hashes.
    furniture = _furnish(rng, rects, types, [footprint for footprint, _ in pieces], doors, cfg)
    rooms = tuple(
        Room(
            id=k,
            type=types[k],
            polygon=((r.x0, r.y0), (r.x1, r.y0), (r.x1, r.y1), (r.x0, r.y1)),
            floor_color=floor_colors[k],
            wall_color=wall_colors[k],
        )
        for k, r in enumerate(rects)
    )
    return Scene(
        name=f"proc-{seed:05d}",
        walls=tuple(walls),
        obstacles=tuple(furniture),
        rooms=rooms,
        ceiling_height=height,
        # Through JSON once so the source holds lists, exactly as a loaded scene does.
        source=json.loads(
            json.dumps(
                {
                    "generator": "procedural",
                    "generator_version": GENERATOR_VERSION,
                    "seed": seed,
                    "config": dataclasses.asdict(cfg),
                    "doors": [
                        {
                            "rooms": list(d.rooms),
                            "center": [round(c, 6) for c in d.center],
                            "width": round(d.hi - d.lo, 6),
                        }
                        for d in doors
                    ],
                }
            )
        ),
    )
