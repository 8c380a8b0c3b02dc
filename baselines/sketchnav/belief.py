"""The belief over the sketch-to-world transform: weighted particles, scored against the agent's own map.

A hypothesis maps a start-frame point (x forward, y left, metres) to sketch pixels (x = column, y = row):

    pixel = start_marker + k * C(a, s) @ R(delta) @ B(h) @ (x, y)

- ``B(h)`` turns the start frame into the canvas so that forward points along the drawn start heading ``h``
  (task v1 gives it; without it ``h = 0`` and ``delta`` covers the whole circle);
- ``R(delta)`` is a rotation of the drawing, ``C(a, s) = [[e^a, s], [0, e^-a]]`` an anisotropy and shear along
  the canvas axes (the high style's hand misjudges proportions per axis, SPEC section 4), and ``k`` the scale in
  pixels per metre. The start marker anchors the transform: it is where the agent started.

Each particle ``(log k, a, s, delta)`` is scored as in Monte Carlo localisation with a likelihood field: every
obstacle point of the exploration map, mapped into the sketch, is likely when it lies near ink (a Gaussian of its
distance to the nearest stroke in metres, mixed with a floor for what the sketch does not draw: furniture, rooms
off the route), and every cell the agent saw free is unlikely when it lands on ink. The score is the mean
log-likelihood times an effective number of independent points (neighbouring cells are not independent
evidence), plus the log-prior. As the map grows the particles are re-scored on all of it, resampled and
jittered: the jitter is the local search that lets the fit follow the drawing's deformation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from skena_baselines.sketchnav.sketchmap import SketchMap


@dataclass(frozen=True)
class BeliefConfig:
    """The particles, their prior and the likelihood field (every value chosen on train episodes: README)."""

    particles: int = 300
    """Hypotheses kept at once."""
    scale_prior: tuple[float, float] = (19.5, 0.21)
    """Median pixels per metre of a 256-px sketch and the spread of its log (train: 19.0-19.8, CV 0.21); scaled
    with the sketch's side."""
    anisotropy_sd: float = 0.08
    """Prior spread of ``a`` (the high style's x/y scales are independent within 0.82-1.18)."""
    shear_sd: float = 0.04
    """Prior spread of the shear ``s``."""
    rotation_sd_degrees: float = 4.0
    """Prior spread of ``delta`` with a heading given (the high style rotates the drawing by up to 7 degrees)."""
    sigma: float = 0.1
    """Spread of an obstacle point's distance to the nearest stroke, metres."""
    floor: float = 0.05
    """Likelihood of an obstacle point the sketch does not explain (furniture, rooms off the route)."""
    free_on_ink: float = 0.1
    """A cell seen free counts as landing on a wall when it lies this close to a stroke, metres."""
    free_penalty: float = 1.0
    """Weight of the free-on-ink term against the obstacle term."""
    effective_points: float = 60.0
    """Independent points the map's evidence is worth (the mean log-likelihood is multiplied by it)."""
    jitter: tuple[float, float, float, float] = (0.02, 0.01, 0.005, math.radians(0.7))
    """Standard deviations of the jitter after resampling: log k, a, s, delta."""
    max_points: int = 1000
    """Obstacle and free points each sampled from the map per update, at most."""
    rotation_grid_degrees: float = 5.0
    """Without a heading, the first update scores a grid of rotations this far apart ..."""
    scale_grid: int = 9
    """... times this many scales over the prior's +-2 spreads, and keeps the best as its particles."""


def base_matrix(heading: float) -> np.ndarray:
    """B(h): start frame (x forward, y left) to canvas pixel offsets (column right, row down), forward along h."""
    c, s = math.cos(heading), math.sin(heading)
    return np.array([[c, -s], [-s, -c]])


def hypothesis_matrix(p: np.ndarray, base: np.ndarray) -> np.ndarray:
    """The 2x2 start-frame-to-pixel matrix of one particle ``(log k, a, s, delta)``."""
    k = math.exp(p[0])
    c, s = math.cos(p[3]), math.sin(p[3])
    aniso = np.array([[math.exp(p[1]), p[2]], [0.0, math.exp(-p[1])]])
    return k * aniso @ np.array([[c, -s], [s, c]]) @ base


@njit(cache=True)
def _scores(particles, base, start, distance, obstacle_pts, free_pts, sigma, floor, free_on_ink,
            free_penalty):  # pragma: no cover - compiled  # fmt: skip
    n = particles.shape[0]
    size = distance.shape[0]
    out = np.empty(n)
    inv2s2 = 1.0 / (2.0 * sigma * sigma)
    log_floor = math.log(floor)
    off_canvas = log_floor  # off the sketch: unexplained, like a point far from every stroke
    for j in range(n):
        k = math.exp(particles[j, 0])
        ea, ena, sh = math.exp(particles[j, 1]), math.exp(-particles[j, 1]), particles[j, 2]
        c, s = math.cos(particles[j, 3]), math.sin(particles[j, 3])
        # M = k * [[ea, sh], [0, ena]] @ [[c, -s], [s, c]] @ base
        r00, r01, r10, r11 = ea * c + sh * s, -ea * s + sh * c, ena * s, ena * c
        m00 = k * (r00 * base[0, 0] + r01 * base[1, 0])
        m01 = k * (r00 * base[0, 1] + r01 * base[1, 1])
        m10 = k * (r10 * base[0, 0] + r11 * base[1, 0])
        m11 = k * (r10 * base[0, 1] + r11 * base[1, 1])
        total = 0.0
        for i in range(obstacle_pts.shape[0]):
            x, y = obstacle_pts[i, 0], obstacle_pts[i, 1]
            col = int(start[0] + m00 * x + m01 * y)
            row = int(start[1] + m10 * x + m11 * y)
            if 0 <= row < size and 0 <= col < size:
                d = distance[row, col] / k
                total += math.log(floor + math.exp(-d * d * inv2s2))
            else:
                total += off_canvas
        obstacle = total / max(1, obstacle_pts.shape[0])
        hits = 0
        for i in range(free_pts.shape[0]):
            x, y = free_pts[i, 0], free_pts[i, 1]
            col = int(start[0] + m00 * x + m01 * y)
            row = int(start[1] + m10 * x + m11 * y)
            if 0 <= row < size and 0 <= col < size and distance[row, col] / k < free_on_ink:
                hits += 1
        free = hits * log_floor / max(1, free_pts.shape[0])
        out[j] = obstacle - log_floor + free_penalty * free
    return out


class TransformBelief:
    """Weighted particles over the sketch-to-world transform of one episode, anchored at the start marker."""

    def __init__(self, sketch: SketchMap, rng: np.random.Generator, config: BeliefConfig | None = None):
        self.config = cfg = config or BeliefConfig()
        self.sketch = sketch
        self.rng = rng
        self.base = base_matrix(sketch.heading if sketch.heading is not None else 0.0)
        self._mean = np.array([math.log(cfg.scale_prior[0] * sketch.size / 256), 0.0, 0.0, 0.0])
        self._sd = np.array([cfg.scale_prior[1], cfg.anisotropy_sd, cfg.shear_sd,
                             math.radians(cfg.rotation_sd_degrees)])  # fmt: skip
        n = cfg.particles
        p = self._mean + rng.standard_normal((n, 4)) * self._sd * np.array([1.5, 1.0, 1.0, 1.0])
        if sketch.heading is None:
            p[:, 3] = rng.uniform(-math.pi, math.pi, n)
        p[0] = self._mean  # the prior's mode is always among the first hypotheses
        self.particles = p
        self.weights = np.full(n, 1.0 / n)
        self.best = self._mean.copy()
        """The highest-scoring particle of the last update (the prior's mode before any)."""
        self.updates = 0

    def log_prior(self, p: np.ndarray) -> np.ndarray:
        z = (p - self._mean) / self._sd
        if self.sketch.heading is None:
            z = z[:, :3]
        return -0.5 * np.sum(z * z, axis=1)

    def score(self, particles: np.ndarray, obstacle_pts: np.ndarray, free_pts: np.ndarray) -> np.ndarray:
        """The log-posterior (up to a constant) of each particle given the map's points (start frame, metres)."""
        cfg = self.config
        obstacles = np.ascontiguousarray(obstacle_pts, dtype=np.float64)
        free = np.ascontiguousarray(free_pts, dtype=np.float64)
        ll = _scores(particles, self.base, self.sketch.start, self.sketch.distance, obstacles, free,
                     cfg.sigma, cfg.floor, cfg.free_on_ink, cfg.free_penalty)  # fmt: skip
        return cfg.effective_points * ll + self.log_prior(particles)

    def update(self, obstacle_pts: np.ndarray, free_pts: np.ndarray, rounds: int = 1) -> None:
        """Re-score every particle on the map so far, then resample and jitter (``rounds`` times)."""
        cfg = self.config
        if self.updates == 0 and self.sketch.heading is None:
            self._grid_start(obstacle_pts, free_pts)
        for _ in range(rounds):
            s = self.score(self.particles, obstacle_pts, free_pts)
            w = np.exp(s - s.max())
            w /= w.sum()
            best = int(np.argmax(s))
            self.best = self.particles[best].copy()
            self.weights = w
            # Systematic resampling, then jitter every copy but the best, which is kept as it is.
            n = len(w)
            positions = (self.rng.random() + np.arange(n)) / n
            idx = np.minimum(np.searchsorted(np.cumsum(w), positions), n - 1)
            p = self.particles[idx] + self.rng.standard_normal((n, 4)) * np.asarray(cfg.jitter)
            p[0] = self.best
            self.particles = p
        self.updates += 1

    def _grid_start(self, obstacle_pts: np.ndarray, free_pts: np.ndarray) -> None:
        """Replace the particles by the best of a grid over rotation and scale (no heading: the likelihood has a
        mode per plausible rotation, too narrow for random particles to find)."""
        cfg = self.config
        rotations = np.radians(np.arange(-180.0, 180.0, cfg.rotation_grid_degrees))
        scales = self._mean[0] + np.linspace(-2, 2, cfg.scale_grid) * self._sd[0]
        grid = np.zeros((len(rotations) * len(scales), 4))
        grid[:, 0] = np.repeat(scales, len(rotations))
        grid[:, 3] = np.tile(rotations, len(scales))
        s = self.score(grid, obstacle_pts, free_pts)
        best = np.argsort(s)[::-1][: len(self.particles)]
        self.particles = grid[np.resize(best, len(self.particles))].copy()

    def matrix(self, p: np.ndarray | None = None) -> np.ndarray:
        """The start-frame-to-pixel matrix of particle ``p`` (default: the best)."""
        return hypothesis_matrix(self.best if p is None else p, self.base)

    def goal(self, p: np.ndarray | None = None) -> np.ndarray:
        """The goal marker mapped into the start frame (x forward, y left, metres) under particle ``p``."""
        return np.linalg.solve(self.matrix(p), self.sketch.goal - self.sketch.start)

    def scale(self) -> float:
        """Pixels per metre of the best hypothesis (the geometric mean of its two axes)."""
        return float(math.sqrt(abs(np.linalg.det(self.matrix()))))

    def to_pixels(self, points: np.ndarray, p: np.ndarray | None = None) -> np.ndarray:
        """(N, 2) start-frame points to (N, 2) sketch pixels (x = column, y = row) under particle ``p``."""
        return self.sketch.start + np.asarray(points, dtype=np.float64) @ self.matrix(p).T
