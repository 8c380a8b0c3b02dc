"""World-to-canvas mappings: a plain similarity for low sketches, a hand's distortions for high ones."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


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

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) world points to (N, 2) float canvas pixels."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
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
        """A world heading at ``origin`` as drawn: radians counter-clockwise from the canvas +x, as displayed."""
        step = 0.3
        pts = self(np.array([origin, (origin[0] + step * math.cos(yaw), origin[1] + step * math.sin(yaw))]))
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
) -> CanvasTransform:
    """A hand's mapping of the region: non-uniform scale, small rotation and shear, a smooth warp."""
    cfg = config or Distortion()
    xmin, ymin, xmax, ymax = bounds
    sx, sy = rng.uniform(*cfg.scale, size=2)
    theta = math.radians(rng.uniform(-cfg.rotation_degrees, cfg.rotation_degrees))
    k = rng.uniform(-cfg.shear, cfg.shear)
    cos, sin = math.cos(theta), math.sin(theta)
    # R(theta) @ [[sx, k], [0, sy]]
    linear = (cos * sx, cos * k - sin * sy, sin * sx, sin * k + cos * sy)
    center = ((xmin + xmax) / 2, (ymin + ymax) / 2)
    linear_t = tuple(float(v) for v in linear)
    # Warp amplitudes are fractions of the canvas, so find the pixel scale without the warp first.
    unwarped = _fit(CanvasTransform(size=size, center=center, scale=1.0, linear=linear_t), points, pad_fraction * size)
    warped = CanvasTransform(
        size=size,
        center=center,
        scale=unwarped.post_scale,
        linear=linear_t,
        warp_amplitude=tuple(float(v) for v in rng.uniform(*cfg.warp, size=2)),
        warp_frequency=tuple(float(v) for v in rng.uniform(0.4, 1.2, size=2)),
        warp_phase=tuple(float(v) for v in rng.uniform(0, 2 * math.pi, size=2)),
    )
    return _fit(warped, points, pad_fraction * size)
