"""Plain top-down drawings of a scene's layout with the start and goal markers.

Until the sketch pipeline lands (occupancy -> layout -> region -> styles), the
environment's ``sketch`` observation is this faithful drawing of the rooms the
shortest path crosses, cropped to them, with no metric scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from skena_bench.dataset.episode import Episode
from skena_bench.scenes.types import Scene

START_COLOR = (40, 90, 230)
"""RGB of the start marker (blue)."""
GOAL_COLOR = (150, 40, 190)
"""RGB of the goal marker (purple)."""
STROKE_COLOR = (30, 30, 30)


@dataclass(frozen=True)
class SketchImage:
    """A sketch and where its markers are."""

    image: np.ndarray
    """uint8 (S, S, 3), white paper."""
    start: np.ndarray
    """float32 (2,), start marker centre (x, y) in [0, 1] of the image width/height."""
    goal: np.ndarray
    """float32 (2,), goal marker centre in [0, 1]."""
    heading: float
    """Start heading in the sketch, radians, counter-clockwise from the image's +x as displayed."""


@dataclass(frozen=True)
class View:
    """A world-to-pixel mapping for a square canvas: x right, world y up becomes image up."""

    x0: float
    y0: float
    scale: float
    size: int

    @classmethod
    def fit(cls, bounds: tuple[float, float, float, float], size: int, pad: float = 0.06) -> View:
        """Fit world ``bounds`` (xmin, ymin, xmax, ymax) into the canvas, keeping aspect."""
        xmin, ymin, xmax, ymax = bounds
        span = max(xmax - xmin, ymax - ymin, 1e-6)
        scale = size * (1 - 2 * pad) / span
        cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
        return cls(x0=cx - size / 2 / scale, y0=cy - size / 2 / scale, scale=scale, size=size)

    def px(self, x: float | np.ndarray, y: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel (col, row) of world points."""
        col = (np.asarray(x) - self.x0) * self.scale
        row = self.size - (np.asarray(y) - self.y0) * self.scale
        return col, row


def _rect_px(view: View, x0: float, y0: float, x1: float, y1: float) -> tuple[tuple[int, int], tuple[int, int]]:
    c0, r0 = view.px(x0, y1)
    c1, r1 = view.px(x1, y0)
    return (int(round(float(c0))), int(round(float(r0)))), (int(round(float(c1))), int(round(float(r1))))


def draw_layout(scene: Scene, view: View, room_ids: set[int] | None = None, furniture: bool = False) -> np.ndarray:
    """White canvas with the chosen rooms' floors (light) and their walls (dark)."""
    img = np.full((view.size, view.size, 3), 255, dtype=np.uint8)
    rooms = [r for r in scene.rooms if room_ids is None or r.id in room_ids]
    for room in rooms:
        cols, rows = view.px(*np.asarray(room.polygon).T)
        pts = np.round(np.stack([cols, rows], axis=1) * 16).astype(np.int32)
        cv2.fillPoly(img, [pts], (246, 246, 242), lineType=cv2.LINE_AA, shift=4)
    keep = _boxes_touching(scene.walls, rooms) if room_ids is not None else scene.walls
    for box in keep:
        cv2.rectangle(img, *_rect_px(view, box.x0, box.y0, box.x1, box.y1), STROKE_COLOR, thickness=-1)
    if furniture:
        for box in _boxes_touching(scene.obstacles, rooms):
            cv2.rectangle(img, *_rect_px(view, box.x0, box.y0, box.x1, box.y1), (150, 150, 150), thickness=-1)
    return img


def _boxes_touching(boxes, rooms, margin: float = 0.11):
    out = []
    for b in boxes:
        for room in rooms:
            xs = [p[0] for p in room.polygon]
            ys = [p[1] for p in room.polygon]
            if (
                b.x0 <= max(xs) + margin
                and b.x1 >= min(xs) - margin
                and b.y0 <= max(ys) + margin
                and b.y1 >= min(ys) - margin
            ):
                out.append(b)
                break
    return out


def draw_markers(img: np.ndarray, view: View, episode: Episode) -> None:
    """A blue start disc with a heading arrow and a purple goal disc, sized to the canvas."""
    r = max(3, int(round(view.size * 0.025)))
    sc, sr = view.px(*episode.start_position)
    gc, gr = view.px(*episode.goal_position)
    start = (int(round(float(sc))), int(round(float(sr))))
    tip = (
        int(round(float(sc) + 3.2 * r * math.cos(episode.start_heading))),
        int(round(float(sr) - 3.2 * r * math.sin(episode.start_heading))),
    )
    cv2.arrowedLine(img, start, tip, START_COLOR, max(1, r // 2), line_type=cv2.LINE_AA, tipLength=0.4)
    cv2.circle(img, start, r, START_COLOR, -1, lineType=cv2.LINE_AA)
    cv2.circle(img, (int(round(float(gc))), int(round(float(gr)))), r, GOAL_COLOR, -1, lineType=cv2.LINE_AA)


def layout_sketch(scene: Scene, episode: Episode, size: int = 256, margin: float = 0.4) -> SketchImage:
    """The rooms the episode's shortest path crosses, drawn top-down and cropped to them, with markers."""
    room_ids = set(episode.rooms)
    xs = [episode.start_position[0], episode.goal_position[0]]
    ys = [episode.start_position[1], episode.goal_position[1]]
    for room in scene.rooms:
        if room.id in room_ids:
            xs += [p[0] for p in room.polygon]
            ys += [p[1] for p in room.polygon]
    view = View.fit((min(xs) - margin, min(ys) - margin, max(xs) + margin, max(ys) + margin), size)
    img = draw_layout(scene, view, room_ids)
    draw_markers(img, view, episode)
    sc, sr = view.px(*episode.start_position)
    gc, gr = view.px(*episode.goal_position)
    return SketchImage(
        image=img,
        start=np.array([float(sc) / size, float(sr) / size], dtype=np.float32),
        goal=np.array([float(gc) / size, float(gr) / size], dtype=np.float32),
        heading=float(math.atan2(math.sin(episode.start_heading), math.cos(episode.start_heading))),
    )
