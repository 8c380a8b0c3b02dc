"""Sampling episodes in a scene: start and goal on free floor, far apart, in different rooms."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from skena_bench.core import Episode
from skena_bench.nav.geodesic import GeodesicCache, GeodesicField, shortest_path
from skena_bench.scenes.grid import NavGrid
from skena_bench.scenes.types import Scene

SEEN_SCENE_SEEDS: tuple[int, ...] = tuple(range(60))
"""Procedural scene seeds used for training and val_seen."""
UNSEEN_SCENE_SEEDS: tuple[int, ...] = tuple(range(1_000_000, 1_000_011))
"""Procedural scene seeds held out for val_unseen; never used for training."""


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
    raise RuntimeError(
        f"no episode satisfying {c} found in scene {scene.name!r} after {max_goals} goals; "
        "the scene may be too small for these constraints"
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
