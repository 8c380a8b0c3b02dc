"""Stage 3: the two abstraction levels.

**Low**: the free floor of the kept rooms traced as polygons (``cv2.approxPolyDP``)
and drawn with clean, even lines: the geometry is kept.
**High**: the kept rooms' walls as a quick hand would draw them: free-hand Bezier
strokes with gaps at doorways, over distorted proportions; furniture and wall
stubs shorter than a hand would bother with are left out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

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
    """Which walls a quick hand draws for the high-abstraction style."""

    min_wall: float = 0.3
    """Wall pieces shorter than this (door jambs, stubs) are omitted, metres."""
    min_opening: float = 0.35
    """Openings narrower than this are drawn closed, metres."""
    wall_probe: float = 0.1
    """A point on a room edge is wall when geometry lies within this distance across it, metres."""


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


def wall_pieces(region: RouteRegion, layout: OccupancyMap, style: HighStyle) -> list[np.ndarray]:
    """World segments (each (2, 2)) of the kept rooms' walls, doorways left open, each wall once."""
    cell = layout.cell
    probes = np.arange(-style.wall_probe, style.wall_probe + 1e-9, cell / 2)
    h, w = layout.free.shape
    pieces: list[np.ndarray] = []
    drawn: list[np.ndarray] = []
    tree = None
    for room in region.rooms:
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
            is_wall = ~free.all(axis=1)
            if tree is not None:
                # A wall another kept room already drew is not drawn twice.
                dist, _ = tree.query(samples, distance_upper_bound=style.wall_probe)
                is_wall &= ~np.isfinite(dist)
            is_wall = _close_small_gaps(is_wall, int(style.min_opening / (length / (n - 1))))
            for i0, i1 in _runs(is_wall):
                if (t[i1] - t[i0]) * length >= style.min_wall:
                    pieces.append(np.array([samples[i0], samples[i1]]))
                    room_samples.append(samples[i0 : i1 + 1])
        if room_samples:
            drawn.extend(room_samples)
            tree = cKDTree(np.concatenate(drawn))
    return pieces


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
