"""Egocentric pinhole cameras rendered with PyBullet's ``getCameraImage``."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from skena_bench.config import CameraConfig, RendererName
from skena_bench.sim._bullet import pybullet

NEAR_PLANE = 0.05
"""Near clipping plane, metres: well below min_depth so near walls still render (and read min_depth)."""
FAR_PLANE = 20.0
"""Far clipping plane, metres: beyond max_depth so far geometry reads max_depth, not background."""


@dataclass
class Frame:
    """One rendered view."""

    depth: np.ndarray
    """float32 (H, W, 1) metres along the optical axis, clipped to [min_depth, max_depth]."""
    rgb: np.ndarray | None
    """uint8 (H, W, 3), or None when RGB was not asked for."""


def buffer_to_metres(buffer: np.ndarray, near: float = NEAR_PLANE, far: float = FAR_PLANE) -> np.ndarray:
    """OpenGL depth-buffer values in [0, 1] to metric z-depth."""
    return far * near / (far - (far - near) * buffer)


class Camera:
    """A camera on the agent at ``config.height``, looking along the agent's heading."""

    def __init__(self, client, config: CameraConfig, renderer: RendererName = "tiny"):
        self.client = client
        self.config = config
        self.renderer = renderer
        if renderer == "egl":
            self._renderer_flag = _enable_egl(client)
        elif renderer == "tiny":
            self._renderer_flag = pybullet.ER_TINY_RENDERER
        else:
            raise ValueError(f"Camera renders with PyBullet ('tiny' or 'egl'), not {renderer!r}; see make_camera")
        self._projection = client.computeProjectionMatrixFOV(
            fov=config.vfov_degrees,
            aspect=config.width / config.image_height,
            nearVal=NEAR_PLANE,
            farVal=FAR_PLANE,
        )

    def view_matrix(self, x: float, y: float, yaw: float) -> list[float]:
        """View matrix of the camera at (x, y, height) facing ``yaw``."""
        h = self.config.height
        target = (x + math.cos(yaw), y + math.sin(yaw), h)
        return self.client.computeViewMatrix(
            cameraEyePosition=(x, y, h), cameraTargetPosition=target, cameraUpVector=(0, 0, 1)
        )

    def render_raw(self, x: float, y: float, yaw: float) -> tuple[np.ndarray, np.ndarray]:
        """The renderer's raw (rgba uint8, depth buffer float32) images; the cost a benchmark measures."""
        cfg = self.config
        _, _, rgba, depth_buffer, _ = self.client.getCameraImage(
            cfg.width,
            cfg.image_height,
            viewMatrix=self.view_matrix(x, y, yaw),
            projectionMatrix=self._projection,
            renderer=self._renderer_flag,
            flags=pybullet.ER_NO_SEGMENTATION_MASK,
            shadow=0,
            lightDirection=(0.3, 0.4, 1.0),
        )
        shape = (cfg.image_height, cfg.width)
        return np.asarray(rgba, dtype=np.uint8).reshape(*shape, 4), np.asarray(depth_buffer, dtype=np.float32).reshape(
            shape
        )

    def render(self, x: float, y: float, yaw: float, rgb: bool = False) -> Frame:
        """Depth in metres, clipped per the task (and RGB when asked)."""
        rgba, buffer = self.render_raw(x, y, yaw)
        depth = np.clip(buffer_to_metres(buffer), self.config.min_depth, self.config.max_depth)
        return Frame(
            depth=depth.astype(np.float32)[..., None], rgb=np.ascontiguousarray(rgba[..., :3]) if rgb else None
        )


def _enable_egl(client) -> int:
    """Load the EGL hardware renderer plugin into this client, or explain why it cannot be used."""
    try:
        import pkgutil

        egl = pkgutil.get_loader("eglRenderer")
        filename = egl.get_filename() if egl is not None else None
        plugin = client.loadPlugin(filename, "_eglRendererPlugin") if filename else -1
    except pybullet.error as exc:  # pragma: no cover - depends on the machine
        raise RuntimeError(f"the EGL renderer plugin failed to load ({exc}); use renderer='tiny'") from exc
    if plugin < 0:
        raise RuntimeError(
            "the EGL renderer needs PyBullet's eglRenderer plugin and a GPU with EGL drivers; "
            "none was found on this machine. Use renderer='tiny' (CPU)."
        )
    return pybullet.ER_BULLET_HARDWARE_OPENGL


def make_camera(world, config: CameraConfig, renderer: str):
    """The camera for a renderer name: PyBullet's (``tiny``, ``egl``) or the column ray caster (``fast``)."""
    if renderer == "fast":
        from skena_bench.sim.fast_render import FastDepthCamera

        return FastDepthCamera(world.scene, config)
    if renderer in ("tiny", "egl"):
        return Camera(world.client, config, renderer)  # type: ignore[arg-type]
    raise ValueError(f"unknown renderer {renderer!r}; choose 'tiny' (CPU, reference), 'fast' (CPU) or 'egl' (GPU)")
