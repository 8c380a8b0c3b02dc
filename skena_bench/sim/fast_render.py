"""An exact column ray caster for scenes made of vertical boxes (procedural walls and furniture).

Every image column is a vertical plane through the camera. A 2D ray in that plane
meets the boxes' footprints at known distances (slab test); each pixel of the
column then hits the first box face it reaches, side or top, or else the floor or
the ceiling. With the same pinhole intrinsics and the same clipping as the
PyBullet camera, depth agrees with the TinyRenderer (see the validation benchmark)
at a small fraction of its cost.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from skena_bench.config import CameraConfig
from skena_bench.errors import InvalidArgument
from skena_bench.scenes.types import Scene
from skena_bench.sim.renderer import Frame

if TYPE_CHECKING:
    from skena_bench.sim.world import World


@njit(cache=True, inline="always")
def _slab(lo, hi, origin, direction):  # pragma: no cover - compiled
    """Ray parameters (enter, leave) of the slab lo..hi along one axis; enter > leave when it is missed."""
    if direction != 0.0:
        t0 = (lo - origin) / direction
        t1 = (hi - origin) / direction
        return (t0, t1) if t0 <= t1 else (t1, t0)
    if lo <= origin <= hi:
        return -np.inf, np.inf
    return np.inf, -np.inf


@njit(cache=True)
def _raycast(boxes, cx, cy, cos_y, sin_y, a_cols, s_rows, cam_h, ceil_h, near, far, out):  # pragma: no cover - compiled
    n_boxes = boxes.shape[0]
    t_in = np.empty(n_boxes)
    t_out = np.empty(n_boxes)
    z_lo = np.empty(n_boxes)
    z_hi = np.empty(n_boxes)
    for u in range(a_cols.shape[0]):
        # Ray direction with unit forward component, so the ray parameter is the z-depth.
        dx = cos_y + a_cols[u] * sin_y
        dy = sin_y - a_cols[u] * cos_y
        n = 0
        for k in range(n_boxes):
            tx0, tx1 = _slab(boxes[k, 0], boxes[k, 2], cx, dx)
            ty0, ty1 = _slab(boxes[k, 1], boxes[k, 3], cy, dy)
            enter = max(tx0, ty0)
            leave = min(tx1, ty1)
            if leave <= enter or leave <= 0.0:
                continue
            # Insertion by entry distance keeps the hits sorted front to back.
            j = n
            enter = max(enter, 0.0)
            while j > 0 and t_in[j - 1] > enter:
                t_in[j] = t_in[j - 1]
                t_out[j] = t_out[j - 1]
                z_lo[j] = z_lo[j - 1]
                z_hi[j] = z_hi[j - 1]
                j -= 1
            t_in[j] = enter
            t_out[j] = leave
            z_lo[j] = boxes[k, 4]
            z_hi[j] = boxes[k, 5]
            n += 1
        for v in range(s_rows.shape[0]):
            s = s_rows[v]
            if s < 0.0:
                best = -cam_h / s  # floor
            elif s > 0.0:
                best = (ceil_h - cam_h) / s  # ceiling
            else:
                best = np.inf
            for j in range(n):
                enter = t_in[j]
                if enter >= best:
                    break
                h = cam_h + s * enter
                if z_lo[j] <= h <= z_hi[j]:
                    best = enter  # the box's side
                elif s < 0.0 and h > z_hi[j]:
                    top = (z_hi[j] - cam_h) / s
                    if top <= t_out[j] and top < best:
                        best = top  # the box's top, seen from above
                elif s > 0.0 and h < z_lo[j]:
                    bottom = (z_lo[j] - cam_h) / s
                    if bottom <= t_out[j] and bottom < best:
                        best = bottom
            out[v, u] = min(max(best, near), far)


class FastDepthCamera:
    """Depth by column ray casting, for scenes of vertical boxes only; a ``Renderer`` without RGB."""

    supports_rgb = False
    needs_world_visuals = False  # it reads the Scene's boxes, not PyBullet's bodies

    def __init__(self, world: World, config: CameraConfig):
        scene = world.scene
        self.config = config
        boxes = [(b.x0, b.y0, b.x1, b.y1, b.z0, b.z1) for b in (*scene.walls, *scene.obstacles)]
        self._boxes = np.ascontiguousarray(np.array(boxes, dtype=np.float64).reshape(-1, 6))
        self._ceiling = float(scene.ceiling_height)
        f = config.focal_length_px
        # PyBullet's renderers sample pixel (row v, column u) at image-plane offsets (u - W/2, H/2 - 1 - v)
        # focal lengths, not at pixel centres; matching that makes both cameras agree pixel for pixel.
        self._a_cols = (np.arange(config.width) - config.width / 2) / f
        self._s_rows = (config.image_height / 2 - 1 - np.arange(config.image_height)) / f

    @staticmethod
    def prepare_client(client) -> None:
        """The ray caster reads the Scene, not the PyBullet client: nothing to load."""

    @staticmethod
    def check_scene(scene: Scene) -> None:
        """An ``InvalidArgument`` (a ValueError) unless ``scene`` is made only of boxes (no triangle meshes)."""
        if not scene.is_extruded:
            raise InvalidArgument(
                f"renderer='fast' draws only scenes built from vertical boxes; scene {scene.name!r} has "
                f"{len(scene.meshes)} triangle mesh(es). Use renderer='tiny' for imported meshes."
            )

    def render_raw(self, x: float, y: float, yaw: float) -> np.ndarray:
        """One frame as the ray caster draws it, z-depth in metres clipped to the task's range, float32 (H, W, 1):
        the cost a benchmark measures."""
        cam = self.config
        out = np.empty((cam.image_height, cam.width, 1), dtype=np.float32)
        _raycast(self._boxes, float(x), float(y), math.cos(yaw), math.sin(yaw), self._a_cols, self._s_rows,
                 cam.height, self._ceiling, cam.min_depth, cam.max_depth, out[..., 0])  # fmt: skip
        return out

    def render(self, x: float, y: float, yaw: float, rgb: bool = False) -> Frame:
        """Depth in metres clipped per the task, as a ``Frame``; an ``InvalidArgument`` when asked for RGB."""
        if rgb:
            raise InvalidArgument("renderer='fast' renders depth only; use renderer='tiny' for RGB")
        return Frame(depth=self.render_raw(x, y, yaw), rgb=None)

    def close(self) -> None:
        """Nothing to free."""
