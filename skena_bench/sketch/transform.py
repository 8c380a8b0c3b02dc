"""World-to-canvas mappings: a plain similarity for low sketches, a hand's distortions for high ones."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from skena_bench.sketch.warp import AxisWarp, room_scale_warp


@dataclass(frozen=True)
class Distortion:
    """Ranges of the proportion distortions of a high-abstraction sketch (one place for all of them)."""

    scale: tuple[float, float] = (0.82, 1.18)
    """Independent x and y scale factors: people misjudge proportions."""
    rotation_degrees: float = 7.0
    """Largest rotation of the whole drawing either way."""
    shear: float = 0.07
    """Largest shear."""
    warp: tuple[float, float] = (0.008, 0.022)
    """Amplitude range of the smooth local warp, as a fraction of the canvas."""
    room_scale: tuple[float, float] = (0.55, 1.8)
    """Range of the factor (log-uniform) rescaling each interval between wall lines, x and y apart: each room at
    its own scale; (1.0, 1.0) keeps relative scale, as pipeline v1's high sketches did."""
    knot_merge: float = 0.3
    """Wall lines closer than this (metres) share one knot of the per-room rescaling (the two faces of a wall)."""
    axis_tolerance_degrees: float = 5.0
    """Room edges within this angle of an axis are wall lines of the rescaling; a room with other edges adds its
    bounding box's sides instead."""

    def __post_init__(self) -> None:
        lo, hi = self.room_scale
        if not 0 < lo <= hi:
            raise ValueError(f"Distortion.room_scale must be a range 0 < min <= max, got {self.room_scale}")
        if self.knot_merge <= 0:
            raise ValueError(f"Distortion.knot_merge must be positive, got {self.knot_merge}")

    @property
    def rescales_rooms(self) -> bool:
        """Whether rooms are rescaled one by one (False: one global distortion keeps relative scale)."""
        return self.room_scale != (1.0, 1.0)


@dataclass(frozen=True)
class CanvasTransform:
    """Maps world points (metres) to canvas pixels (x = column, y = row), fitting a region in a square canvas."""

    size: int
    center: tuple[float, float]
    """World point mapped near the canvas centre."""
    scale: float
    """Pixels per metre before distortion."""
    linear: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 1.0)
    """Row-major 2x2 matrix applied about the canvas centre (identity for low sketches)."""
    warp_amplitude: tuple[float, float] = (0.0, 0.0)
    warp_frequency: tuple[float, float] = (1.0, 1.0)
    warp_phase: tuple[float, float] = (0.0, 0.0)
    post_scale: float = 1.0
    post_offset: tuple[float, float] = (0.0, 0.0)
    pre: AxisWarp | None = None
    """Per-axis warp applied to world points first (high sketches: each room at its own scale); ``center`` is
    then a point of the warped plane."""

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) world points to (N, 2) float canvas pixels."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        return self._canvas(p if self.pre is None else self.pre(p))

    def curve(self, points: np.ndarray, closed: bool = False) -> np.ndarray:
        """A world polyline (or polygon, ``closed``) as drawn: with a vertex wherever ``pre`` bends it."""
        return self(points if self.pre is None else self.pre.densify(points, closed))

    def _canvas(self, p: np.ndarray) -> np.ndarray:
        half = self.size / 2
        u = (p[:, 0] - self.center[0]) * self.scale
        v = -(p[:, 1] - self.center[1]) * self.scale  # world y up, image rows down
        a, b, c, d = self.linear
        x, y = a * u + b * v, c * u + d * v
        # A smooth low-frequency warp: each axis displaced by a sine of the other coordinate.
        ax, ay = self.warp_amplitude
        fx, fy = self.warp_frequency
        px, py = self.warp_phase
        x = x + ax * self.size * np.sin(2 * math.pi * fx * y / self.size + px)
        y = y + ay * self.size * np.sin(2 * math.pi * fy * x / self.size + py)
        return np.stack(
            [x * self.post_scale + half + self.post_offset[0], y * self.post_scale + half + self.post_offset[1]], 1
        )

    def heading(self, origin: tuple[float, float], yaw: float) -> float:
        """A world heading at ``origin`` as drawn: radians counter-clockwise from the canvas +x, as displayed.

        The per-axis warp is followed exactly (its slopes on the side the heading leaves by) and the smooth rest
        of the mapping over a 1 mm step: the direction as drawn at the marker. Without a per-axis warp the step is
        pipeline v1's 0.3 m, so those headings stay bit for bit what they were."""
        step = 0.3
        if self.pre is not None:
            origin, yaw = self.pre.direction(origin, yaw)
            step = 1e-3
        pts = self._canvas(np.array([origin, (origin[0] + step * math.cos(yaw), origin[1] + step * math.sin(yaw))]))
        dx, dy = pts[1] - pts[0]
        return math.atan2(-dy, dx)


def _fit(transform: CanvasTransform, points: np.ndarray, pad: float) -> CanvasTransform:
    """The same transform rescaled and shifted so ``points`` fill the canvas up to ``pad`` pixels."""
    base = CanvasTransform(**{**transform.__dict__, "post_scale": 1.0, "post_offset": (0.0, 0.0)})
    q = base(points)
    lo, hi = q.min(axis=0), q.max(axis=0)
    span = float(max(hi - lo)) or 1.0
    s = (transform.size - 2 * pad) / span
    half = transform.size / 2
    mid = (lo + hi) / 2 - half
    return CanvasTransform(
        **{**base.__dict__, "post_scale": s, "post_offset": (float(-mid[0] * s), float(-mid[1] * s))}
    )


def similarity(bounds: tuple[float, float, float, float], points: np.ndarray, size: int, pad_fraction: float = 0.07):
    """Axis-aligned, uniform-scale mapping of the region into the canvas (low sketches)."""
    xmin, ymin, xmax, ymax = bounds
    base = CanvasTransform(size=size, center=((xmin + xmax) / 2, (ymin + ymax) / 2), scale=1.0)
    return _fit(base, points, pad_fraction * size)


def distorted(
    bounds: tuple[float, float, float, float],
    points: np.ndarray,
    size: int,
    rng: np.random.Generator,
    config: Distortion | None = None,
    pad_fraction: float = 0.08,
    rooms: list[np.ndarray] | None = None,
) -> CanvasTransform:
    """A hand's mapping of the region: each of the ``rooms`` (world polygons) rescaled on its own (when the
    config says so and rooms are given), then non-uniform scale, small rotation and shear, a smooth warp."""
    cfg = config or Distortion()
    xmin, ymin, xmax, ymax = bounds
    pre = None
    if rooms is not None and cfg.rescales_rooms:
        pre = room_scale_warp(rooms, bounds, rng, cfg.room_scale, cfg.knot_merge, cfg.axis_tolerance_degrees)
    sx, sy = rng.uniform(*cfg.scale, size=2)
    theta = math.radians(rng.uniform(-cfg.rotation_degrees, cfg.rotation_degrees))
    k = rng.uniform(-cfg.shear, cfg.shear)
    cos, sin = math.cos(theta), math.sin(theta)
    # R(theta) @ [[sx, k], [0, sy]]
    linear = (cos * sx, cos * k - sin * sy, sin * sx, sin * k + cos * sy)
    center = ((xmin + xmax) / 2, (ymin + ymax) / 2)
    if pre is not None:
        center = tuple(float(v) for v in pre(np.array([center]))[0])
    linear_t = tuple(float(v) for v in linear)
    # Warp amplitudes are fractions of the canvas, so find the pixel scale without the warp first.
    plain = CanvasTransform(size=size, center=center, scale=1.0, linear=linear_t, pre=pre)
    unwarped = _fit(plain, points, pad_fraction * size)
    warped = CanvasTransform(
        size=size,
        center=center,
        scale=unwarped.post_scale,
        linear=linear_t,
        pre=pre,
        warp_amplitude=tuple(float(v) for v in rng.uniform(*cfg.warp, size=2)),
        warp_frequency=tuple(float(v) for v in rng.uniform(0.4, 1.2, size=2)),
        warp_phase=tuple(float(v) for v in rng.uniform(0, 2 * math.pi, size=2)),
    )
    return _fit(warped, points, pad_fraction * size)
