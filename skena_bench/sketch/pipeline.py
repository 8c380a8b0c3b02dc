"""The sketch pipeline, stage by stage: occupancy -> layout -> route region -> style -> markers -> checks."""

from __future__ import annotations

import dataclasses
import hashlib
import math
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np

from skena_bench.config import TaskConfig
from skena_bench.core import Episode, SketchStyle
from skena_bench.errors import UserError
from skena_bench.scenes.types import Room, Scene
from skena_bench.sketch.markers import MarkerStyle, draw_markers, marker_radius
from skena_bench.sketch.occupancy import DenoiseConfig, OccupancyMap, denoise, occupancy_map
from skena_bench.sketch.region import RouteRegion, route_region
from skena_bench.sketch.route import passable_cells, route
from skena_bench.sketch.strokes import FreehandStyle, draw_strokes, plan_strokes
from skena_bench.sketch.styles import (
    HighStyle,
    LowStyle,
    draw_low,
    drawn_rooms,
    drawn_walls,
    free_polygons,
    high_walls,
)
from skena_bench.sketch.transform import CanvasTransform, Distortion, distorted, similarity

PIPELINE_VERSION = 2
"""Bump when the pipeline's output changes for the same inputs (datasets record it). 2: high sketches rescale
each room on their own, close some doorways, merge collinear walls, leave small rooms out and hesitate now and
then; low sketches are byte for byte those of version 1."""
_TASK = TaskConfig()


@dataclass(frozen=True)
class SketchConfig:
    """Every knob of the pipeline, in one frozen place."""

    size: int = 256
    """Side of the square sketch, pixels."""
    cell: float = _TASK.grid_cell
    """Occupancy cell size, metres."""
    agent_height: float = _TASK.agent_height
    """Height of the occupancy slab, metres."""
    agent_radius: float = _TASK.agent_radius
    """Radius the A* route keeps from walls, metres."""
    denoise: DenoiseConfig = field(default_factory=DenoiseConfig)
    low: LowStyle = field(default_factory=LowStyle)
    high: HighStyle = field(default_factory=HighStyle)
    strokes: FreehandStyle = field(default_factory=FreehandStyle)
    distortion: Distortion = field(default_factory=Distortion)
    markers: MarkerStyle = field(default_factory=MarkerStyle)
    max_attempts: int = 6
    """Regenerations allowed when a quality check fails, before the episode is dropped."""
    max_marker_ink: float = 0.35
    """A marker is buried when more than this fraction of its disc is covered by strokes."""


SKETCH_KEYS_SINCE_V1: dict[str, dict[str, Any]] = {
    "distortion": {"room_scale": [1.0, 1.0], "knot_merge": 0.3, "axis_tolerance_degrees": 5.0},
    "high": {"min_room_area": 0.0, "door_closed": 0.0, "route_door_closed": 0.0, "max_door": 1.6, "route_probe": 0.1,
             "merge_gap": 0.0, "merge_offset": 0.06, "merge_angle_degrees": 3.0, "segment_px": [140.0, 140.0],
             "complexity": [8, 40]},
    "markers": {"heading_arrow": True},
    "strokes": {"repeat_probability": 0.0, "restart_probability": 0.0, "repeat_offset_px": [0.8, 2.2]},
}  # fmt: skip
"""The keys ``SketchConfig`` gained with sketch pipeline 2, with the values that draw what pipeline 1 drew (no
per-room rescaling, no closed doorways, every room, v1's stroke length, no hesitation, the heading arrow): a
manifest of pipeline 1 lacks them and reads as if it had these (``pipeline_1_config``)."""


def pipeline_1_config(size: int = 256) -> SketchConfig:
    """The ``SketchConfig`` of sketch pipeline 1 (sor-procedural-v2's sketches): the defaults, with every knob
    pipeline 2 added set to what pipeline 1 drew (``SKETCH_KEYS_SINCE_V1``)."""
    cfg = SketchConfig(size=size)
    parts = {}
    for part, values in SKETCH_KEYS_SINCE_V1.items():
        fixed = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
        parts[part] = dataclasses.replace(getattr(cfg, part), **fixed)
    return dataclasses.replace(cfg, **parts)


@dataclass(frozen=True, eq=False)
class Sketch:
    """A finished sketch and its data (SPEC section 2)."""

    image: np.ndarray
    """uint8 (S, S, 3)."""
    start: np.ndarray
    """float32 (2,), start marker centre (x, y) in [0, 1]."""
    goal: np.ndarray
    """float32 (2,), goal marker centre in [0, 1]."""
    heading: float
    """Start heading as drawn, radians counter-clockwise from the image +x as displayed."""
    style: SketchStyle
    room_ids: tuple[int, ...]
    """Rooms the route crosses (a high sketch leaves the small ones among them out, ``HighStyle.min_room_area``)."""
    strokes: int
    """Pen strokes (high) or polygon edges (low) drawn."""
    attempts: int
    """1 when the first drawing passed every check."""
    transform: CanvasTransform
    """The world-to-canvas mapping it was drawn with, for figures, tests and measurements (no observation holds it)."""


@dataclass(frozen=True, eq=False)
class SketchStages:
    """Every intermediate product, for figures and ``skena-bench sketch show``."""

    occupancy: OccupancyMap
    layout: OccupancyMap
    route: np.ndarray
    region: RouteRegion


class SketchQualityError(UserError, RuntimeError):
    """No drawing of this episode passed the quality checks."""


def layout_of(scene: Scene, config: SketchConfig) -> tuple[OccupancyMap, OccupancyMap]:
    """(occupancy, denoised layout) of a scene, computed once per scene and config."""
    key = ("sketch-layout", config.cell, config.agent_height, config.denoise)

    def compute() -> tuple[OccupancyMap, OccupancyMap]:
        occ = occupancy_map(scene, config.cell, config.agent_height)
        return occ, denoise(occ, config.denoise)

    return scene.memo(key, compute)


def stages(scene: Scene, episode: Episode, config: SketchConfig | None = None) -> SketchStages:
    """Stages 1-2 for an episode: occupancy, layout, A* route and the kept region."""
    cfg = config or SketchConfig()
    occ, layout = layout_of(scene, cfg)
    key = ("route-passable", cfg.cell, cfg.agent_height, cfg.denoise, cfg.agent_radius)
    passable = scene.memo(key, lambda: passable_cells(layout, cfg.agent_radius))
    path = route(layout, episode.start_position, episode.goal_position, cfg.agent_radius, passable)
    return SketchStages(occupancy=occ, layout=layout, route=path, region=route_region(scene, layout, path))


def episode_rng(episode_id: str, style: SketchStyle, seed: int, attempt: int) -> np.random.Generator:
    """The generator for one drawing: a function of the episode, style, seed and attempt only."""
    digest = hashlib.sha256(f"{episode_id}|{style.value}|{seed}".encode()).digest()
    return np.random.default_rng([int.from_bytes(digest[:8], "little"), attempt, PIPELINE_VERSION])


def _region_points(rooms: tuple[Room, ...], episode: Episode) -> np.ndarray:
    return np.concatenate(
        [np.asarray(r.polygon) for r in rooms] + [np.array([episode.start_position, episode.goal_position])]
    )


def _free_mask(polygons: list[np.ndarray], transform: CanvasTransform, size: int) -> np.ndarray:
    """Canvas pixels inside the drawn floor (even-odd fill, so obstacle holes stay out), through the whole
    mapping (a high sketch's rooms each at their own scale)."""
    mask = np.zeros((size, size), dtype=np.uint8)
    cv2.fillPoly(mask, [np.round(transform.curve(p, closed=True) * 16).astype(np.int32) for p in polygons], 1, shift=4)
    return mask.astype(bool)


def _quality_problem(
    ink: np.ndarray, free: np.ndarray, start_px: np.ndarray, goal_px: np.ndarray, radius: int, style, cfg: SketchConfig
) -> str | None:
    """Why this drawing fails the automated review, or None when it passes."""
    size = ink.shape[0]
    yy, xx = np.mgrid[0:size, 0:size]
    for name, p in (("start", start_px), ("goal", goal_px)):
        if not (radius <= p[0] < size - radius and radius <= p[1] < size - radius):
            return f"{name} marker off the canvas"
        r, c = int(p[1]), int(p[0])
        if not free[r, c]:
            return f"{name} marker not on the sketch's free space"
        disc = (xx - p[0]) ** 2 + (yy - p[1]) ** 2 <= radius**2
        if ink[disc].mean() > cfg.max_marker_ink:
            return f"{name} marker buried in strokes"
    if style is SketchStyle.LOW:
        open_paper = ~cv2.dilate(ink.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        count, labels = cv2.connectedComponents(open_paper.astype(np.uint8), connectivity=4)
        s = labels[int(start_px[1]), int(start_px[0])]
        g = labels[int(goal_px[1]), int(goal_px[0])]
        if s == 0 or s != g:
            return "start and goal not connected through the sketch's free space"
        if s == labels[0, 0]:
            return "start lies outside the drawn layout"
    return None


def draw_sketch(
    scene: Scene,
    episode: Episode,
    style: SketchStyle | str,
    seed: int = 0,
    config: SketchConfig | None = None,
    stage_data: SketchStages | None = None,
) -> Sketch:
    """The episode's sketch in ``style``; regenerated until it passes the quality checks.

    Raises ``SketchQualityError`` when ``config.max_attempts`` drawings all fail.
    """
    cfg = config or SketchConfig()
    style = SketchStyle(style)
    st = stage_data or stages(scene, episode, cfg)
    size = cfg.size
    problems = []
    if style is SketchStyle.LOW:
        points = _region_points(st.region.rooms, episode)
        low_polygons = free_polygons(st.region, st.layout, cfg.low)
    else:
        rooms = drawn_rooms(st.region, episode.start_position, episode.goal_position, cfg.high)
        room_polygons = [np.asarray(r.polygon, dtype=np.float64) for r in rooms]
        points = _region_points(rooms, episode)
        walls = high_walls(rooms, st.layout, st.route, cfg.high)
    for attempt in range(cfg.max_attempts):
        rng = episode_rng(episode.episode_id, style, seed, attempt)
        canvas = np.full((size, size, 3), 255, dtype=np.uint8)
        if style is SketchStyle.LOW:
            transform = similarity(st.region.bounds, points, size)
            ink = draw_low(canvas, low_polygons, transform, cfg.low)
            n_strokes = sum(len(p) for p in low_polygons)
            free = _free_mask(low_polygons, transform, size)
        else:
            transform = distorted(st.region.bounds, points, size, rng, cfg.distortion, rooms=room_polygons)
            pieces = drawn_walls(walls, rng, cfg.high)
            pen = replace(cfg.strokes, max_segment_px=cfg.high.stroke_length_px(len(pieces)))
            planned = plan_strokes([transform.curve(p) for p in pieces], rng, pen, size)
            ink = draw_strokes(canvas, planned)
            n_strokes = len(planned)
            free = _free_mask(room_polygons, transform, size)
        start_px = transform(np.array([episode.start_position]))[0]
        goal_px = transform(np.array([episode.goal_position]))[0]
        heading = transform.heading(episode.start_position, episode.start_heading)
        radius = marker_radius(size, cfg.markers)
        problem = _quality_problem(ink, free, start_px, goal_px, radius, style, cfg)
        if problem is None:
            draw_markers(canvas, start_px, heading, goal_px, cfg.markers)
            return Sketch(
                image=canvas,
                start=(start_px / size).astype(np.float32),
                goal=(goal_px / size).astype(np.float32),
                heading=float(math.atan2(math.sin(heading), math.cos(heading))),
                style=style,
                room_ids=st.region.room_ids,
                strokes=n_strokes,
                attempts=attempt + 1,
                transform=transform,
            )
        problems.append(problem)
    raise SketchQualityError(
        f"episode {episode.episode_id}: no {style.value} sketch passed the checks in {cfg.max_attempts} attempts "
        f"({'; '.join(sorted(set(problems)))})"
    )
