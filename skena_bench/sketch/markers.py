"""Start and goal markers: drawn on sketches, and found again on sketches a person drew."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

START_COLOR = (40, 90, 230)
"""RGB of the start marker (blue)."""
GOAL_COLOR = (150, 40, 190)
"""RGB of the goal marker (purple)."""


@dataclass(frozen=True)
class MarkerStyle:
    """Sizes of the markers, as fractions of the canvas side."""

    radius: float = 0.022
    """Disc radius."""
    arrow: float = 0.075
    """Length of the start heading arrow."""
    heading_arrow: bool = True
    """Draw the start heading arrow (task v1); False draws the two discs only, as task v2 (the paper) shows them."""


def marker_radius(size: int, style: MarkerStyle) -> int:
    """Marker disc radius in pixels for a canvas of ``size``."""
    return max(3, int(round(size * style.radius)))


def draw_markers(canvas: np.ndarray, start: np.ndarray, heading: float, goal: np.ndarray, style: MarkerStyle) -> None:
    """A blue start disc (with a short arrow along ``heading`` when ``style.heading_arrow``) and a purple goal
    disc (pixel coordinates)."""
    size = canvas.shape[0]
    r = marker_radius(size, style)
    s = (int(round(float(start[0]))), int(round(float(start[1]))))
    if style.heading_arrow:
        length = style.arrow * size
        tip = (
            int(round(float(start[0]) + length * math.cos(heading))),
            int(round(float(start[1]) - length * math.sin(heading))),
        )
        cv2.arrowedLine(canvas, s, tip, START_COLOR, max(1, r // 2), line_type=cv2.LINE_AA, tipLength=0.45)
    cv2.circle(canvas, s, r, START_COLOR, -1, lineType=cv2.LINE_AA)
    g = (int(round(float(goal[0]))), int(round(float(goal[1]))))
    cv2.circle(canvas, g, r, GOAL_COLOR, -1, lineType=cv2.LINE_AA)
