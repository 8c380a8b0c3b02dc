"""Plain top-down drawings of a scene's true layout (for ``env.render`` and figures, not observations)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from skena_bench.core import Episode
from skena_bench.scenes.types import Scene
from skena_bench.sketch.markers import MarkerStyle, draw_markers

STROKE_COLOR = (30, 30, 30)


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


def draw_episode_markers(img: np.ndarray, view: View, episode: Episode) -> None:
    """The start (with heading arrow) and goal markers of an episode on a top-down view."""
    start = np.array([float(v) for v in view.px(*episode.start_position)])
    goal = np.array([float(v) for v in view.px(*episode.goal_position)])
    draw_markers(img, start, episode.start_heading, goal, MarkerStyle())
