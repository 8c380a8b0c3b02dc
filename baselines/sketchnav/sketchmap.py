"""The sketch as a map: ink to walls with the markers taken out, its distance field, and where the markers are.

A sketch (SPEC section 2) is white paper with dark strokes for walls, a blue start marker and a purple goal
marker (task v1 adds a blue heading arrow). Ink is every dark, unsaturated pixel; the markers are saturated and
never ink. A door is a gap in the ink and stays one: nothing here closes gaps. The distance from every pixel to
the nearest ink is what the belief scores observations against (a likelihood field, as in Monte Carlo
localisation); the ink itself, mapped into the world, is what the planner avoids.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from skena_bench.errors import InvalidArgument


class SketchUnreadable(InvalidArgument):
    """The observation's sketch or markers cannot be read; the message says what was wrong."""


@dataclass(frozen=True)
class InkConfig:
    """What counts as ink on the paper."""

    max_value: int = 150
    """A pixel is ink when its brightest channel is at most this (strokes are drawn at 4-50, paper at 255)."""
    max_saturation: int = 60
    """... and its channels differ by at most this (the markers are saturated blue and purple)."""
    min_ink_fraction: float = 0.002
    """A sketch with less ink than this fraction of its pixels shows no walls: it is refused as blank."""


@dataclass(frozen=True, eq=False)
class SketchMap:
    """One episode's sketch, read once at reset."""

    size: int
    """Side of the square sketch, pixels."""
    ink: np.ndarray
    """bool (S, S): wall strokes, markers excluded."""
    walls: np.ndarray
    """bool (S, S): the ink grown by one pixel, what the planner maps into the world as drawn walls."""
    distance: np.ndarray
    """float32 (S, S): pixels from each pixel to the nearest ink."""
    start: np.ndarray
    """float64 (2,): start marker centre, pixels (x = column, y = row)."""
    goal: np.ndarray
    """float64 (2,): goal marker centre, pixels."""
    heading: float | None
    """The start heading as drawn (radians counter-clockwise from the canvas +x as displayed), or None when the
    task gives none (then the belief searches every rotation)."""


def _marker(observation: dict[str, Any], key: str) -> np.ndarray:
    if key not in observation:
        raise SketchUnreadable(f"the observation has no {key!r}; sketchnav needs both marker positions")
    p = np.asarray(observation[key], dtype=np.float64).reshape(-1)
    if p.shape != (2,) or not np.all(np.isfinite(p)) or np.any(p < 0) or np.any(p > 1):
        raise SketchUnreadable(
            f"{key}={np.asarray(observation[key]).tolist()}: give the marker centre as (x, y) in [0, 1] of the sketch"
        )
    return p


def read_sketch(observation: dict[str, Any], config: InkConfig | None = None) -> SketchMap:
    """The ``SketchMap`` of an observation's ``sketch``, ``sketch_start``, ``sketch_goal`` (and ``sketch_heading``).

    Raises ``SketchUnreadable`` for a sketch that is not an (S, S, 3) uint8 image, a blank one, or markers that
    are missing or off the canvas.
    """
    cfg = config or InkConfig()
    if "sketch" not in observation:
        raise SketchUnreadable("the observation has no 'sketch'; sketchnav navigates by the sketch")
    image = np.asarray(observation["sketch"])
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] != image.shape[1] or image.dtype != np.uint8:
        raise SketchUnreadable(f"sketch of shape {image.shape} and dtype {image.dtype}; give (S, S, 3) uint8")
    size = image.shape[0]
    start = _marker(observation, "sketch_start") * size
    goal = _marker(observation, "sketch_goal") * size
    hi = image.max(axis=2)
    lo = image.min(axis=2)
    ink = (hi <= cfg.max_value) & (hi.astype(np.int16) - lo <= cfg.max_saturation)
    if ink.mean() < cfg.min_ink_fraction:
        raise SketchUnreadable(
            f"the sketch shows no walls ({int(ink.sum())} dark pixels of {size * size}); draw walls as dark strokes "
            "on white paper"
        )
    distance = cv2.distanceTransform((~ink).astype(np.uint8), cv2.DIST_L2, 5)
    heading = None
    if "sketch_heading" in observation:
        h = float(np.asarray(observation["sketch_heading"], dtype=np.float64).reshape(-1)[0])
        if not math.isfinite(h):
            raise SketchUnreadable(f"sketch_heading={h}: give the start heading in radians, or leave it out")
        heading = h
    walls = cv2.dilate(ink.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    return SketchMap(size=size, ink=ink, walls=walls, distance=distance.astype(np.float32), start=start, goal=goal,
                     heading=heading)  # fmt: skip
