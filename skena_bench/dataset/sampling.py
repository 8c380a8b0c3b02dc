"""Sampling episodes in a scene: start and goal on free floor, far apart, in different rooms."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from skena_bench.core import Episode
from skena_bench.nav.geodesic import GeodesicCache, GeodesicField, shortest_path
from skena_bench.scenes.grid import NavGrid
from skena_bench.scenes.types import Scene

SEEN_SCENE_SEEDS: tuple[int, ...] = tuple(range(60))
"""Procedural scene seeds used for training and val_seen."""
UNSEEN_SCENE_SEEDS: tuple[int, ...] = tuple(range(1_000_000, 1_000_030))
"""Procedural scene seeds held out for val_unseen; never used for training. 30 from v3 on (SPEC: at least 30), so
400 unseen episodes come from 30 scenes, about 13 each, where v2's 11 gave 36 each and one scene's layout weighed on
the unseen score three times as much."""
V2_UNSEEN_SCENE_SEEDS: tuple[int, ...] = UNSEEN_SCENE_SEEDS[:11]
"""The unseen scene seeds of SoR-procedural v2 (60:11, the paper's Matterport3D split)."""


@dataclass(frozen=True)
class EpisodeConstraints:
    """What makes a start-goal pair a valid SkeNa episode (SPEC section 4)."""

    min_geodesic: float = 5.0
    """Shortest allowed start-goal geodesic distance, metres."""
    max_geodesic: float = 30.0
    """Longest allowed start-goal geodesic distance, metres."""
    min_rooms: int = 2
    """The shortest path must cross at least this many rooms."""
    min_ratio: float = 1.1
    """Geodesic / Euclidean distance must be at least this (no straight-line episodes)."""
    min_clearance: float = 0.05
    """Start and goal keep this much space beyond the agent radius, metres."""


class NoEpisodeFound(RuntimeError):
    """A scene's draws found no episode keeping the constraints: the scene cannot be used for them.

    A ``RuntimeError`` as before, so callers that caught that keep working; ``scene`` names the scene and
    ``reason`` says why (without the scene's name), for a build that skips the scene with a note.
    """

    def __init__(self, scene: str, reason: str):
        super().__init__(f"scene {scene!r}: {reason}")
        self.scene = scene
        self.reason = reason

    def __reduce__(self):  # raised in a build's worker processes: it must cross back to the build intact
        return type(self), (self.scene, self.reason)


@dataclass(frozen=True)
class Feasibility:
    """What a scene's navigable floor offers an episode, and whether that can keep the constraints.

    A cheap check made before a build draws any episode (``scene_feasibility``): a scene it rejects cannot yield
    an episode, whatever the draws. One it passes may still fail on the rules it does not check (the geodesic /
    Euclidean ratio, the rooms the shortest path actually crosses); the sampler then raises ``NoEpisodeFound``.
    """

    reach: float
    """Longest geodesic distance found between two start/goal cells of one navigable region, metres: a lower
    bound of the longest there is (farthest-point sweeps), 0 when there is no such cell."""
    region_area: float
    """Navigable area of the region ``reach`` was found in, m^2."""
    navigable_area: float
    """Navigable area of the whole scene for this agent, m^2."""
    rooms: int
    """Rooms that region's navigable floor touches (the most a shortest path in it can cross)."""
    problem: str | None
    """Why no episode can be drawn (what the scene has against what the constraints need), or None."""

    @property
    def ok(self) -> bool:
        """Whether the scene passed: it may hold an episode."""
        return self.problem is None


def scene_feasibility(grid: NavGrid, constraints: EpisodeConstraints | None = None, max_sweeps: int = 4) -> Feasibility:
    """Whether ``grid`` can hold an episode under ``constraints``: some connected navigable region must have start /
    goal cells (as ``sample_episode`` picks them: clearance beyond the agent radius) a geodesic distance of at least
    ``min_geodesic`` apart, and its floor must touch ``min_rooms`` rooms.

    The distance is a farthest-point sweep (from one cell, the farthest cell; from that one, the farthest again; up to
    ``max_sweeps`` fields while the distance grows) with the sampler's own fast-marching fields, so it is a distance
    the sampler finds too, and at most the longest there is. The regions are tried from the largest; one too small
    to reach ``min_geodesic`` (its cells laid end to end are shorter) is not marched. The numbers reported are the
    first region's that passes, or else the one that comes closest (enough rooms first, then the longest reach).
    A few fields per scene, where the sampler marches one per goal, up to 50, before it gives up.
    """
    c = constraints or EpisodeConstraints()
    area = grid.cell * grid.cell
    navigable_area = float(grid.navigable.sum()) * area
    roomy = grid.navigable & (grid.clearance >= grid.radius + c.min_clearance)
    labels, count = ndimage.label(grid.navigable)  # 4-connected: the neighbours fast marching steps between
    sizes = np.bincount(labels.ravel(), minlength=count + 1)
    has_roomy = np.bincount(labels[roomy], minlength=count + 1) > 0
    boxes = ndimage.find_objects(labels)
    regions = [int(k) for k in np.argsort(-sizes, kind="stable") if k > 0 and has_roomy[k]]
    if not regions:
        return Feasibility(0.0, 0.0, navigable_area, 0, f"it has no floor with the clearance a start or goal needs "
                           f"(the {grid.radius:g} m agent radius plus {c.min_clearance:g} m; {navigable_area:.1f} "
                           "m^2 navigable in all)")  # fmt: skip
    best: tuple[bool, float, int, int] | None = None  # (enough rooms, reach, region, rooms) of the closest region
    for k in regions:
        if best is not None and sizes[k] * grid.cell * math.sqrt(2) < c.min_geodesic:
            break  # this region, and every smaller one, is too small to pass
        window = boxes[k - 1]
        region = labels[window] == k
        rooms = len(np.setdiff1d(np.unique(grid.room_ids[window][region]), [-1]))
        reach = _region_reach(grid, window, region, roomy[window] & region, max_sweeps)
        tried = (rooms >= c.min_rooms, reach, k, rooms)
        if best is None or tried[:2] > best[:2]:
            best = tried
        if rooms >= c.min_rooms and reach >= c.min_geodesic:
            break
    _, reach, k, rooms = best  # type: ignore[misc]
    region_area = float(sizes[k]) * area
    has = (f"its longest geodesic reach is {reach:.2f} m, in a navigable region of {region_area:.1f} m^2 "
           f"({navigable_area:.1f} m^2 navigable in all) touching {rooms} room(s)")  # fmt: skip
    problem = None
    if reach < c.min_geodesic:
        problem = f"{has}; an episode needs a geodesic distance of at least {c.min_geodesic:g} m"
    elif rooms < c.min_rooms:
        problem = f"{has}; an episode's path crosses at least {c.min_rooms} rooms"
    return Feasibility(reach=reach, region_area=region_area, navigable_area=navigable_area, rooms=rooms,
                       problem=problem)  # fmt: skip


def _region_reach(
    grid: NavGrid, window: tuple[slice, slice], region: np.ndarray, ends: np.ndarray, max_sweeps: int
) -> float:
    """Farthest-point sweeps between the start / goal cells ``ends`` of one connected ``region`` of ``grid`` (both
    masks of the cells of ``window``, the region's bounding box): the longest geodesic distance found, metres.

    The fields are marched on the bounding box (a cell wider each side) with only the region navigable, as the
    sampler's fields on the whole grid give the same distances inside one region.
    """
    rows, cols = window
    r0, c0 = max(rows.start - 1, 0), max(cols.start - 1, 0)
    box = (slice(r0, rows.stop + 1), slice(c0, cols.stop + 1))
    navigable = np.zeros(grid.navigable[box].shape, dtype=bool)
    navigable[rows.start - r0 : rows.stop - r0, cols.start - c0 : cols.stop - c0] = region
    sub = NavGrid(
        x0=grid.x0 + c0 * grid.cell,
        y0=grid.y0 + r0 * grid.cell,
        cell=grid.cell,
        radius=grid.radius,
        occupied=grid.occupied[box],
        navigable=navigable,
        clearance=grid.clearance[box],
        room_ids=grid.room_ids[box],
    )
    cells = np.argwhere(ends) + (rows.start - r0, cols.start - c0)
    at = cells[0]  # the first in row order: on the region's edge, a good start for the first sweep
    reach = 0.0
    for _ in range(max_sweeps):
        goal = tuple(float(v) for v in sub.to_world(*at))
        field = GeodesicField(sub, goal).field[cells[:, 0], cells[:, 1]]  # type: ignore[arg-type]
        far = int(np.argmax(np.where(np.isfinite(field), field, -1.0)))
        if field[far] <= reach:
            break
        reach, at = float(field[far]), cells[far]
    return reach


def rooms_along(grid: NavGrid, path: np.ndarray) -> tuple[int, ...]:
    """Room ids a polyline passes through, in order, consecutive repeats and -1 removed."""
    rooms: list[int] = []
    for x, y in path:
        rid = grid.room_at(float(x), float(y))
        if rid >= 0 and (not rooms or rooms[-1] != rid):
            rooms.append(rid)
    return tuple(rooms)


def sample_episode(
    scene: Scene,
    grid: NavGrid,
    rng: np.random.Generator,
    episode_id: str,
    constraints: EpisodeConstraints | None = None,
    cache: GeodesicCache | None = None,
    max_goals: int = 50,
    starts_per_goal: int = 20,
) -> Episode:
    """A random valid episode in ``scene``; every draw comes from ``rng``."""
    c = constraints or EpisodeConstraints()
    roomy = np.argwhere(grid.navigable & (grid.clearance >= grid.radius + c.min_clearance))
    if len(roomy) == 0:
        raise ValueError(f"scene {scene.name!r} has no navigable floor for this agent")
    for _ in range(max_goals):
        gr, gc = roomy[int(rng.integers(len(roomy)))]
        gx, gy = (float(v) for v in grid.to_world(gr, gc))
        field = cache.field(grid, (gx, gy)) if cache is not None else GeodesicField(grid, (gx, gy))
        d = field.field[roomy[:, 0], roomy[:, 1]]
        sx_all, sy_all = grid.to_world(roomy[:, 0], roomy[:, 1])
        euclid = np.hypot(sx_all - gx, sy_all - gy)
        ok = (d >= c.min_geodesic) & (d <= c.max_geodesic) & (d >= c.min_ratio * np.maximum(euclid, 1e-9))
        candidates = np.flatnonzero(ok)
        if len(candidates) == 0:
            continue
        for idx in rng.choice(candidates, size=min(starts_per_goal, len(candidates)), replace=False):
            sx, sy = float(sx_all[idx]), float(sy_all[idx])
            rooms = rooms_along(grid, shortest_path(field, (sx, sy)))
            if len(set(rooms)) < c.min_rooms:
                continue
            heading = float(rng.uniform(-math.pi, math.pi))
            return Episode(
                episode_id=episode_id,
                scene_id=scene.name,
                start_position=(sx, sy),
                start_heading=heading,
                goal_position=(gx, gy),
                geodesic_distance=float(d[idx]),
                euclidean_distance=float(euclid[idx]),
                rooms=rooms,
                scene_seed=scene.source.get("seed"),
            )
    raise NoEpisodeFound(
        scene.name,
        f"no start keeps the episode rules with any of {max_goals} goals drawn (a shortest path of "
        f"{c.min_geodesic:g}-{c.max_geodesic:g} m, at least {c.min_ratio:g} times the straight line, crossing at "
        f"least {c.min_rooms} rooms): the scene is too small, too straight or in too few rooms for them",
    )


def rule_problem(
    grid: NavGrid, episode: Episode, constraints: EpisodeConstraints, tolerance: float = 1e-5
) -> str | None:
    """Why a stored episode breaks the rules ``sample_episode`` draws by on ``grid``, or None when it keeps them.

    Start and goal stand on roomy navigable floor, the stored geodesic and Euclidean distances are
    the grid's (within ``tolerance`` metres: stored values are rounded), the geodesic lies within the
    constraints' bounds and ratio, and the rooms stored are those the shortest path crosses.
    """
    c = constraints
    for name, (x, y) in (("start", episode.start_position), ("goal", episode.goal_position)):
        row, col = grid.to_cell(x, y)
        if not grid.is_navigable(x, y):
            return f"the {name} {(x, y)} is not on navigable floor"
        if grid.clearance[row, col] < grid.radius + c.min_clearance:
            return f"the {name} {(x, y)} is closer than {c.min_clearance} m beyond the agent radius to an obstacle"
    field = GeodesicField(grid, episode.goal_position)
    d0 = field.distance(*episode.start_position)
    if abs(d0 - episode.geodesic_distance) > tolerance:
        return f"stored geodesic distance {episode.geodesic_distance:.6f} m, the grid gives {d0:.6f} m"
    (sx, sy), (gx, gy) = episode.start_position, episode.goal_position
    euclid = math.hypot(sx - gx, sy - gy)
    if abs(euclid - episode.euclidean_distance) > tolerance:
        return f"stored Euclidean distance {episode.euclidean_distance:.6f} m, the positions give {euclid:.6f} m"
    if not c.min_geodesic <= d0 <= c.max_geodesic:
        return f"geodesic distance {d0:.3f} m outside {c.min_geodesic}..{c.max_geodesic} m"
    if d0 < c.min_ratio * euclid:
        return f"geodesic / Euclidean ratio {d0 / euclid:.3f} below {c.min_ratio}"
    rooms = rooms_along(grid, shortest_path(field, episode.start_position))
    if rooms != episode.rooms:
        return f"stored rooms {list(episode.rooms)}, the shortest path crosses {list(rooms)}"
    if len(set(rooms)) < c.min_rooms:
        return f"the shortest path crosses {len(set(rooms))} rooms, fewer than {c.min_rooms}"
    return None
