"""Egocentric pinhole cameras rendered with PyBullet's ``getCameraImage`` (renderers ``tiny`` and ``egl``)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from skena_bench.config import CameraConfig
from skena_bench.sim._bullet import pybullet
from skena_bench.sim.renderer import Frame

if TYPE_CHECKING:
    from skena_bench.scenes.types import Scene
    from skena_bench.sim.world import World

NEAR_PLANE = 0.05
"""Near clipping plane, metres: well below min_depth so near walls still render (and read min_depth)."""
FAR_PLANE = 20.0
"""Far clipping plane, metres: beyond max_depth so far geometry reads max_depth, not background."""


def buffer_to_metres(buffer: np.ndarray, near: float = NEAR_PLANE, far: float = FAR_PLANE) -> np.ndarray:
    """OpenGL depth-buffer values in [0, 1] to metric z-depth."""
    return far * near / (far - (far - near) * buffer)


class PyBulletCamera:
    """A camera on the agent at ``config.height``, looking along the agent's heading, drawn by PyBullet.

    Subclasses pick PyBullet's renderer (``renderer_flag``) and load what it needs (``prepare_client``).
    """

    supports_rgb = True
    needs_world_visuals = True

    renderer_flag: int = pybullet.ER_TINY_RENDERER
    """The ``getCameraImage`` renderer of this camera."""

    def __init__(self, world: World, config: CameraConfig):
        self.client = world.client
        self.config = config
        self._projection = self.client.computeProjectionMatrixFOV(
            fov=config.vfov_degrees,
            aspect=config.width / config.image_height,
            nearVal=NEAR_PLANE,
            farVal=FAR_PLANE,
        )

    @staticmethod
    def prepare_client(client) -> None:
        """The TinyRenderer needs nothing loaded."""

    @staticmethod
    def check_scene(scene: Scene) -> None:
        """PyBullet draws every scene: boxes and triangle meshes alike."""

    def view_matrix(self, x: float, y: float, yaw: float) -> list[float]:
        """View matrix of the camera at (x, y, height) facing ``yaw``."""
        h = self.config.height
        target = (x + math.cos(yaw), y + math.sin(yaw), h)
        return self.client.computeViewMatrix(
            cameraEyePosition=(x, y, h), cameraTargetPosition=target, cameraUpVector=(0, 0, 1)
        )

    def render_raw(self, x: float, y: float, yaw: float) -> tuple[np.ndarray, np.ndarray]:
        """One frame as PyBullet draws it, (rgba uint8, depth buffer float32): the cost a benchmark measures."""
        cfg = self.config
        _, _, rgba, depth_buffer, _ = self.client.getCameraImage(
            cfg.width,
            cfg.image_height,
            viewMatrix=self.view_matrix(x, y, yaw),
            projectionMatrix=self._projection,
            renderer=self.renderer_flag,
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

    def close(self) -> None:
        """Nothing to free: the world's client is the world's."""


class TinyCamera(PyBulletCamera):
    """PyBullet's TinyRenderer on the CPU: the reference renderer, depth and RGB."""


class EGLCamera(PyBulletCamera):
    """PyBullet's hardware OpenGL renderer through the EGL plugin (a GPU, or Mesa's llvmpipe on a CPU)."""

    renderer_flag = pybullet.ER_BULLET_HARDWARE_OPENGL

    def __init__(self, world: World, config: CameraConfig):
        if world.prepared_by is not EGLCamera.prepare_client:
            raise RuntimeError(
                "the EGL renderer draws only bodies created after its plugin was loaded: build the world with "
                "World(scene, task, prepare=EGLCamera.prepare_client)"
            )
        super().__init__(world, config)

    @staticmethod
    def prepare_client(client) -> None:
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
                "the EGL renderer needs PyBullet's eglRenderer plugin and EGL drivers; "
                "none was found on this machine. Use renderer='tiny' (CPU)."
            )
