"""What a sketch tells a reader who trusts its scale: the goal read off the markers in the start frame.

A sketch has no metric scale; a reader who assumes one (``px_per_metre``, the same for every sketch) and the drawn
start heading reads the goal as ``R(-heading) (goal_px - start_px) / px_per_metre``. How far that lands from the true
goal measures how much a style distorts scale and direction (``benchmarks/sketch_scale_error.py``).
"""

from __future__ import annotations

import math

import numpy as np

from skena_bench.core import Episode
from skena_bench.sketch.pipeline import Sketch


def marker_pixels(sketch: Sketch) -> float:
    """Pixels between the start and the goal marker."""
    return float(np.hypot(*((sketch.goal - sketch.start).astype(np.float64) * sketch.image.shape[0])))


def goal_read_off(sketch: Sketch, px_per_metre: float) -> np.ndarray:
    """The goal as read off the sketch at ``px_per_metre``, in the drawn start frame (x forward, y left), metres."""
    side = sketch.image.shape[0]
    return markers_read_off(sketch.start, sketch.goal, sketch.heading, px_per_metre / side)


def markers_read_off(start: np.ndarray, goal: np.ndarray, heading: float, per_metre: float) -> np.ndarray:
    """The goal read off markers at ``start`` and ``goal`` (fractions of the canvas, x right, y down) and the drawn
    ``heading``, at ``per_metre`` canvas fractions per metre: in the start frame (x forward, y left), metres."""
    d = np.subtract(goal, start).astype(np.float64)
    up = np.array([d[0], -d[1]])  # image rows grow downwards; the heading is counter-clockwise as displayed
    return _rotated(up, -heading) / per_metre


def true_goal(episode: Episode) -> np.ndarray:
    """The goal in the start frame (x forward, y left), metres."""
    return _rotated(np.subtract(episode.goal_position, episode.start_position), -episode.start_heading)


def _rotated(v: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])
