"""The exploration map: depth frames and odometry splatted top-down into a fixed grid in the episode's start frame.

The shared front end of SkeNavigator's map branch (SPEC section 6): each depth
image becomes a point cloud with the camera's intrinsics, placed in the start
frame by the odometry ``pose`` (x forward, y left, yaw; SPEC section 1), and
splatted into two boolean channels:

- ``obstacles``: cells holding a point whose height above the floor lies in
  ``obstacle_min_height..obstacle_max_height``. A reading at ``max_depth`` means
  "nothing nearer" and never makes an obstacle. A reading at ``min_depth`` means
  "something at or nearer than min_depth", somewhere on the ray, so it makes no
  obstacle either, and at obstacle height it leaves its column unexplored:
  marking it at min_depth put marks behind the wall, and the explored area
  through it, whenever the agent walked beside a wall (measured on expert walks,
  ``benchmarks/mapping_iou.py``: obstacle precision 0.95 -> 0.97, explored IoU
  0.978 -> 0.984); what is that near was in view, and mapped, steps earlier.
- ``explored``: the floor area the view swept this far. Every image column is a
  vertical plane through the camera; along it the agent sees free space, at
  obstacle heights, up to the nearest obstacle point of the column (nowhere
  when it holds a min_depth reading), or out to ``max_depth`` of z-depth when
  the column has none (a max_depth reading still proves the ray clear that far).
  The frame's explored area is the outline through the camera and these column
  end points; between two neighbouring
  columns it keeps to the nearer of their two reaches, so a depth edge (a door
  frame, a wardrobe's side) never claims what it hides. The cells whose centre
  lies inside the outline are marked, the floor in the camera's near blind spot
  (about 1 m ahead at 0.88 m and 79 degrees) included. Splatting only the floor
  points would leave that blind spot and the widening gaps between far rows
  unexplored; the outline is exact between columns, and one scan-line fill per
  frame (about 0.2 ms for 128 px on two cores, ``benchmarks/mapping_iou.py``).

Map axes: a square ``(size, size)`` array, the start at its centre, drawn as a
top-down image with the start heading up: the row index grows backward (row 0 is
farthest forward, +x) and the column index grows to the right (column 0 is
farthest left, +y). Cell ``(row, col)`` covers start-frame
``x in ((size/2 - row - 1) * cell, (size/2 - row) * cell]`` and likewise
``y`` with ``col``; ``MapConfig.to_cell`` and ``MapConfig.to_point`` convert.
Points off the map are dropped.

``visible_ground_truth`` is the privileged counterpart for evaluation: the true
free and occupied cells of the scene that the camera's frustum reached with a
clear line of sight, in the same grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from numba import njit
from scipy import ndimage

from skena_bench.config import CameraConfig, TaskConfig
from skena_bench.errors import InvalidArgument
from skena_bench.scenes.grid import occupancy_slice

if TYPE_CHECKING:
    from collections.abc import Sequence

    from skena_bench.scenes.types import Scene

_TASK = TaskConfig()


@dataclass(frozen=True)
class MapConfig:
    """The exploration map's grid and what counts as an obstacle."""

    size: int = 640
    """Side of the square map, cells; the start lies at its centre (640 cells of 5 cm reach 16 m each way)."""
    cell: float = _TASK.grid_cell
    """Side of a cell, metres."""
    obstacle_min_height: float = 0.25
    """Points at least this high above the floor are obstacles, metres (lower ones are floor or low clutter)."""
    obstacle_max_height: float = _TASK.camera.height + 0.07
    """Points higher than this are not obstacles (upper walls, ceiling), metres: the camera height plus a little."""
    camera: CameraConfig = field(default_factory=lambda: _TASK.camera)
    """The depth camera: height, field of view and depth range (the resolution is read from each depth image)."""

    def __post_init__(self) -> None:
        if self.size < 2:
            raise InvalidArgument(f"map size={self.size} cells; give at least 2")
        if not self.cell > 0:
            raise InvalidArgument(f"map cell={self.cell} m; give a positive cell size")
        if not 0.0 <= self.obstacle_min_height < self.obstacle_max_height:
            raise InvalidArgument(
                f"need 0 <= obstacle_min_height < obstacle_max_height, got "
                f"{self.obstacle_min_height}, {self.obstacle_max_height}"
            )

    def to_cell(self, x: float | np.ndarray, y: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) int64 of the cells holding start-frame points (x forward, y left); may lie off the map."""
        half = self.size / 2
        row = np.floor(half - np.asarray(x, dtype=np.float64) / self.cell).astype(np.int64)
        col = np.floor(half - np.asarray(y, dtype=np.float64) / self.cell).astype(np.int64)
        return row, col

    def to_point(self, row: int | np.ndarray, col: int | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Start-frame (x, y) float64 of cell centres."""
        half = self.size / 2
        return (half - np.asarray(row) - 0.5) * self.cell, (half - np.asarray(col) - 0.5) * self.cell


@dataclass(frozen=True)
class CameraRays:
    """Per-pixel ray slopes: pixel (row v, col u) at z-depth d sees the camera-frame point
    (forward d, left d * left[u], up d * up[v]); arrays are read-only."""

    left: np.ndarray
    """float64 (W,): leftward offset per metre of depth of each column (positive on the image's left)."""
    up: np.ndarray
    """float64 (H,): upward offset per metre of depth of each row (positive above the horizon, row 0 on top)."""


@lru_cache(maxsize=32)
def camera_rays(camera: CameraConfig, width: int, height: int) -> CameraRays:
    """The ray slopes of a ``width`` x ``height`` image with ``camera``'s field of view, computed once per size."""
    f = (width / 2) / math.tan(math.radians(camera.hfov_degrees) / 2)
    # The renderers' convention (skena_bench/sim/fast_render.py, FastDepthCamera, which matches PyBullet's
    # computeProjectionMatrixFOV pixel for pixel): pixel (v, u) is sampled at image-plane offsets
    # (u - W/2, H/2 - 1 - v) focal lengths, u to the right and v downward; right is the agent's -y (left negative).
    left = -(np.arange(width) - width / 2) / f
    up = (height / 2 - 1 - np.arange(height)) / f
    left.setflags(write=False)
    up.setflags(write=False)
    return CameraRays(left=left, up=up)


@njit(cache=True)
def _fill_polygon(mask, rows, cols):  # pragma: no cover - compiled
    """Set the cells of ``mask`` whose centres (integer coordinates) lie inside the polygon (rows, cols).

    A scan line per cell row; each edge adds its crossings only to the rows it spans, half-open in y so a
    vertex on a scan line is counted once.
    """
    n = rows.shape[0]
    size_r, size_c = mask.shape
    r0 = max(0, int(math.ceil(rows.min())))
    r1 = min(size_r - 1, int(math.floor(rows.max())))
    if r1 < r0:
        return
    counts = np.zeros(r1 - r0 + 2, dtype=np.int64)
    for k in range(n):
        ya, yb = rows[k], rows[(k + 1) % n]
        lo = max(r0, int(math.ceil(min(ya, yb))))
        hi = min(r1, int(math.ceil(max(ya, yb))) - 1)
        for r in range(lo, hi + 1):
            counts[r - r0 + 1] += 1
    starts = np.cumsum(counts)
    fill = starts[:-1].copy()
    crossings = np.empty(starts[-1])
    for k in range(n):
        ya, yb = rows[k], rows[(k + 1) % n]
        xa, xb = cols[k], cols[(k + 1) % n]
        lo = max(r0, int(math.ceil(min(ya, yb))))
        hi = min(r1, int(math.ceil(max(ya, yb))) - 1)
        for r in range(lo, hi + 1):
            crossings[fill[r - r0]] = xa + (r - ya) * (xb - xa) / (yb - ya)
            fill[r - r0] += 1
    for r in range(r0, r1 + 1):
        xs = np.sort(crossings[starts[r - r0] : starts[r - r0 + 1]])
        for k in range(0, xs.shape[0] - 1, 2):
            c0 = max(0, int(math.ceil(xs[k])))
            c1 = min(size_c - 1, int(math.ceil(xs[k + 1])) - 1)
            mask[r, c0 : c1 + 1] = True


@njit(cache=True)
def _splat_frame(
    depth, left, up, cam_h, z_lo, z_hi, min_depth, max_depth, px, py, yaw, half, inv, obstacles, explored
):  # pragma: no cover - compiled
    n_rows, n_cols = depth.shape
    size = obstacles.shape[0]
    c, s = math.cos(yaw), math.sin(yaw)
    # A reading at max_depth says only "nothing nearer", one at min_depth "something at or nearer, who knows
    # where" (the margins absorb float32 clipping). The latter, at obstacle height, leaves its column unexplored.
    far = max_depth * (1.0 - 1e-6)
    too_near = min_depth * (1.0 + 1e-6)
    # Each column is clear at obstacle heights up to its nearest obstacle point (or max_depth without one).
    reach = np.full(n_cols, max_depth)
    for v in range(n_rows):
        for u in range(n_cols):
            z = np.float64(depth[v, u])
            if z >= far:
                continue
            h = cam_h + z * up[v]
            if h < z_lo or h > z_hi:
                continue
            if z <= too_near:
                reach[u] = 0.0
                continue
            reach[u] = min(reach[u], z)
            lat = z * left[u]
            row = int(math.floor(half - (px + c * z - s * lat) * inv))
            col = int(math.floor(half - (py + s * z + c * lat) * inv))
            if 0 <= row < size and 0 <= col < size:
                obstacles[row, col] = True
    # The outline: the camera, then each column's end point followed by a step onto the next column's ray at
    # the nearer of the two reaches. Only the nearer reach is trusted between two columns: a depth edge (a door
    # frame, a wardrobe's side) hides what lies between them. Vertices in continuous cell coordinates.
    n = 2 * n_cols
    rows = np.empty(n)
    cols = np.empty(n)
    rows[0] = half - px * inv - 0.5
    cols[0] = half - py * inv - 0.5
    for k in range(1, n):
        u = (k - 1) // 2
        if k % 2 == 1:
            z, lu = reach[u], left[u]
        else:
            z = min(reach[u], reach[u + 1])
            lu = left[u + 1] if reach[u] <= reach[u + 1] else left[u]
        lat = z * lu
        rows[k] = half - (px + c * z - s * lat) * inv - 0.5
        cols[k] = half - (py + s * z + c * lat) * inv - 0.5
    _fill_polygon(explored, rows, cols)


def _splat(
    obstacles: np.ndarray, explored: np.ndarray, depth: np.ndarray, pose: Sequence[float], config: MapConfig
) -> None:
    """Mark one frame's obstacle points and explored outline into the two channels, in place."""
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.ndim != 2:
        raise InvalidArgument(f"depth of shape {np.shape(depth)}; give an (H, W, 1) or (H, W) image in metres")
    x, y, yaw = (float(v) for v in np.asarray(pose, dtype=np.float64).reshape(3))
    cam = config.camera
    rays = camera_rays(cam, d.shape[1], d.shape[0])
    band = (config.obstacle_min_height, config.obstacle_max_height)
    _splat_frame(d, rays.left, rays.up, cam.height, *band, cam.min_depth, cam.max_depth, x, y, yaw,
                 config.size / 2, 1.0 / config.cell, obstacles, explored)  # fmt: skip


def frame_map(
    depth: np.ndarray, pose: Sequence[float] | np.ndarray, config: MapConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """One frame's (obstacles, explored), each bool (size, size) in the start frame (axes: module docstring).

    ``depth`` is z-depth in metres, float32 (H, W, 1) or (H, W), as the env observes it;
    ``pose`` is the odometry (x forward, y left, yaw) relative to the start.
    """
    config = config or MapConfig()
    obstacles = np.zeros((config.size, config.size), dtype=bool)
    explored = np.zeros((config.size, config.size), dtype=bool)
    _splat(obstacles, explored, depth, pose, config)
    return obstacles, explored


class ExplorationMap:
    """The episode's exploration map so far: ``obstacles`` and ``explored``, bool (size, size), start frame.

    ``update(depth, pose)`` adds a frame in place (the union of every frame's
    ``frame_map``); ``reset()`` clears both channels for a new episode. Row index
    grows backward, column index to the right: the start heading is up
    (see the module docstring and ``MapConfig.to_cell``).
    """

    def __init__(self, config: MapConfig | None = None):
        self.config = config or MapConfig()
        shape = (self.config.size, self.config.size)
        self.obstacles = np.zeros(shape, dtype=bool)
        """bool (size, size): some frame saw a point at obstacle height in the cell."""
        self.explored = np.zeros(shape, dtype=bool)
        """bool (size, size): some frame's view swept the cell's centre (up to each column's first obstacle)."""
        self.frames = 0
        """Frames added since the last reset."""

    def reset(self) -> None:
        """Clear both channels (a new episode starts at the map centre)."""
        self.obstacles.fill(False)
        self.explored.fill(False)
        self.frames = 0

    def update(self, depth: np.ndarray, pose: Sequence[float] | np.ndarray) -> None:
        """Add one observation's ``depth`` (metres, (H, W, 1)) seen from odometry ``pose`` (x, y, yaw)."""
        _splat(self.obstacles, self.explored, depth, pose, self.config)
        self.frames += 1

    def to_cell(self, x: float | np.ndarray, y: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) of the cells holding start-frame points; see ``MapConfig.to_cell``."""
        return self.config.to_cell(x, y)

    def to_point(self, row: int | np.ndarray, col: int | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Start-frame (x, y) of cell centres; see ``MapConfig.to_point``."""
        return self.config.to_point(row, col)


# -- ground truth, for evaluation (privileged: reads the scene) ------------------------------------------------


@njit(cache=True)
def _first_block(top, gx0, gy0, gcell, wx, wy, ux, uy, length, z0, slope):  # pragma: no cover - compiled
    """Ground distance at which the line from (wx, wy, z0) along the unit ground direction (ux, uy), rising
    ``slope`` per metre, first meets a cell whose top is higher than the line; inf when it clears ``length``."""
    n_rows, n_cols = top.shape
    t = gcell
    while t < length:
        i = int(math.floor((wy + uy * t - gy0) / gcell))
        j = int(math.floor((wx + ux * t - gx0) / gcell))
        if 0 <= i < n_rows and 0 <= j < n_cols and top[i, j] > z0 + slope * t:
            return t
        t += gcell
    return np.inf


@njit(cache=True)
def _visible_cells(
    top, inside, gx0, gy0, gcell, size, cell, sx, sy, h0, poses, cam_h, left_min, left_max, up_min, max_depth,
    free_seen, occupied_seen,
):  # pragma: no cover - compiled  # fmt: skip
    n_rows, n_cols = top.shape
    c0, s0 = math.cos(h0), math.sin(h0)
    half = size / 2
    for k in range(poses.shape[0]):
        px, py, yaw = poses[k, 0], poses[k, 1], poses[k, 2]
        cp, sp = math.cos(yaw), math.sin(yaw)
        wx, wy = sx + c0 * px - s0 * py, sy + s0 * px + c0 * py
        # The frustum's footprint is the triangle camera - far left corner - far right corner.
        xs = (px, px + cp * max_depth - sp * max_depth * left_max, px + cp * max_depth - sp * max_depth * left_min)
        ys = (py, py + sp * max_depth + cp * max_depth * left_max, py + sp * max_depth + cp * max_depth * left_min)
        r0 = max(0, int(math.floor(half - max(xs) / cell)))
        r1 = min(size - 1, int(math.floor(half - min(xs) / cell)))
        q0 = max(0, int(math.floor(half - max(ys) / cell)))
        q1 = min(size - 1, int(math.floor(half - min(ys) / cell)))
        for r in range(r0, r1 + 1):
            x = (half - r - 0.5) * cell
            for q in range(q0, q1 + 1):
                y = (half - q - 0.5) * cell
                dx, dy = x - px, y - py
                fwd = cp * dx + sp * dy
                lat = -sp * dx + cp * dy
                if fwd <= 0.0 or fwd > max_depth or lat > fwd * left_max or lat < fwd * left_min:
                    continue
                tx, ty = sx + c0 * x - s0 * y, sy + s0 * x + c0 * y
                i = int(math.floor((ty - gy0) / gcell))
                j = int(math.floor((tx - gx0) / gcell))
                if i < 0 or i >= n_rows or j < 0 or j >= n_cols:
                    continue
                length = math.hypot(dx, dy)
                ux, uy = (tx - wx) / length, (ty - wy) / length
                height = top[i, j]
                if height <= 0.0:
                    # Free floor: seen when nothing in the slab stands between it and the camera.
                    if inside[i, j] and _first_block(top, gx0, gy0, gcell, wx, wy, ux, uy, length, 0.0, 0.0) > length:
                        free_seen[r, q] = True
                    continue
                if height >= cam_h:
                    # Tall: seen at camera height, over whatever lower geometry lies between.
                    block = _first_block(top, gx0, gy0, gcell, wx, wy, ux, uy, length, cam_h, 0.0)
                elif (height - cam_h) / fwd >= up_min:
                    # Low, inside the vertical field of view: its top is seen from above unless hidden.
                    block = _first_block(top, gx0, gy0, gcell, wx, wy, ux, uy, length, cam_h, (height - cam_h) / length)
                else:
                    continue
                # Seen when the line of sight gets into the map cell before meeting geometry.
                if block >= length - 0.75 * cell:
                    occupied_seen[r, q] = True


def _slab_tops(scene: Scene, config: MapConfig, cell: float) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(top, inside_rooms, x0, y0) on ``occupancy_slice``'s grid of ``cell``: top is the height of the geometry
    in each cell's slab, metres (0 for free cells; infinite for mesh cells, whose height is not rasterised)."""
    lo, hi = config.obstacle_min_height, config.obstacle_max_height
    occupied, inside, x0, y0 = occupancy_slice(scene, cell, lo, hi)
    top = np.zeros(occupied.shape, dtype=np.float64)
    for box in (*scene.walls, *scene.obstacles):
        if box.z1 > lo and box.z0 < hi:
            rows = slice(max(0, math.floor((box.y0 - y0) / cell)), math.ceil((box.y1 - y0) / cell))
            cols = slice(max(0, math.floor((box.x0 - x0) / cell)), math.ceil((box.x1 - x0) / cell))
            np.maximum(top[rows, cols], box.z1, out=top[rows, cols])
    top[occupied & (top == 0.0)] = np.inf
    return top, inside, x0, y0


def visible_ground_truth(
    scene: Scene,
    start_position: tuple[float, float],
    start_heading: float,
    poses: np.ndarray,
    config: MapConfig | None = None,
    truth_cell: float = 0.01,
) -> tuple[np.ndarray, np.ndarray]:
    """(free_seen, occupied_seen), bool (size, size) in the map's grid: the map cells whose centre lies in the
    scene's true free space or geometry (slab ``obstacle_min_height..obstacle_max_height``, ``occupancy_slice``
    at ``truth_cell`` metres) and that some pose saw.

    ``poses`` are start-frame (x, y, yaw), float (N, 3), of an episode starting at world ``start_position`` facing
    ``start_heading``. Only cells in a frame's horizontal field of view, out to ``max_depth`` of z-depth, count.
    A free cell is seen when its line of sight crosses no geometry (what the map's explored channel means); an
    occupied cell when a line of sight gets into the cell at camera height, over lower geometry, or, for
    geometry lower than the camera, to its top inside the vertical field of view.
    """
    config = config or MapConfig()
    cam = config.camera
    top, inside, gx0, gy0 = _slab_tops(scene, config, truth_cell)
    rays = camera_rays(cam, cam.width, cam.image_height)
    free_seen = np.zeros((config.size, config.size), dtype=bool)
    occupied_seen = np.zeros_like(free_seen)
    _visible_cells(top, inside, gx0, gy0, truth_cell, config.size, config.cell, float(start_position[0]),
                   float(start_position[1]), float(start_heading), np.asarray(poses, dtype=np.float64).reshape(-1, 3),
                   cam.height, float(rays.left.min()), float(rays.left.max()), float(rays.up.min()), cam.max_depth,
                   free_seen, occupied_seen)  # fmt: skip
    return free_seen, occupied_seen


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1.0 when both are empty)."""
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / union) if union else 1.0


def fraction_near(a: np.ndarray, b: np.ndarray, cells: int = 1) -> float:
    """Fraction of ``a``'s cells within ``cells`` cells (Chebyshev) of a cell of ``b`` (1.0 when ``a`` is empty):
    ``fraction_near(map, truth)`` is a precision, ``fraction_near(truth, map)`` a recall, forgiving small offsets."""
    n = np.count_nonzero(a)
    if not n:
        return 1.0
    near_b = ndimage.binary_dilation(b, np.ones((2 * cells + 1, 2 * cells + 1), dtype=bool))
    return float(np.count_nonzero(a & near_b) / n)
