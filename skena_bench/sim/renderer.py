"""The renderer seam: what a renderer draws and declares, and the table of renderers by name.

Adding a renderer takes one new module and one line in ``RENDERERS``:

1. write ``skena_bench/sim/my_render.py`` with a class that satisfies ``Renderer``:
   ``__init__(self, world, config)`` (a ``World`` and a ``CameraConfig``), the class
   attributes ``supports_rgb`` and ``needs_world_visuals``, the staticmethods
   ``prepare_client(client)`` and ``check_scene(scene)``, and ``render``, ``render_raw`` and ``close``;
2. add ``"mine": RendererSpec("skena_bench.sim.my_render:MyRenderer", "one line for --help"),``
   to ``RENDERERS`` below.

``SkeNaEnv(renderer="mine")``, ``skena-bench eval --renderer mine`` and
``skena-bench bench --renderers mine`` then find it. The module is imported only
when its name is looked up, so importing this table costs neither PyBullet nor numba.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from skena_bench.errors import InvalidArgument, did_you_mean

if TYPE_CHECKING:
    from skena_bench.config import CameraConfig
    from skena_bench.scenes.types import Scene
    from skena_bench.sim.world import World


@dataclass
class Frame:
    """One rendered view."""

    depth: np.ndarray
    """float32 (H, W, 1) metres along the optical axis, clipped to [min_depth, max_depth]."""
    rgb: np.ndarray | None
    """uint8 (H, W, 3), or None when RGB was not asked for."""


@runtime_checkable
class Renderer(Protocol):
    """An egocentric camera on the agent: depth (and RGB where supported) of a ``World``'s scene.

    Built as ``cls(world, config)``; the world stays the caller's (``close`` frees only
    what the renderer itself holds).
    """

    supports_rgb: ClassVar[bool]
    """Whether ``render(..., rgb=True)`` gives RGB; a depth-only renderer refuses it."""
    needs_world_visuals: ClassVar[bool]
    """Whether it draws the PyBullet world's visual bodies (the world builds them only then)."""

    @staticmethod
    def prepare_client(client: Any) -> None:
        """Load into a fresh world's PyBullet client what the renderer needs before any body exists.

        ``World(..., prepare=cls.prepare_client)`` calls it first: PyBullet's EGL plugin draws only
        bodies created after it was loaded. Most renderers need nothing here.
        """

    @staticmethod
    def check_scene(scene: Scene) -> None:
        """Return if it renders ``scene`` exactly, else raise an ``InvalidArgument`` (a ValueError) naming the
        renderer, what it cannot draw and which renderer to use instead."""

    def render(self, x: float, y: float, yaw: float, rgb: bool = False) -> Frame:
        """The view from (x, y) at the camera height facing ``yaw``: depth in metres clipped per the
        ``CameraConfig``, and uint8 RGB when ``rgb`` (a ValueError where ``supports_rgb`` is False)."""

    def render_raw(self, x: float, y: float, yaw: float) -> Any:
        """Draw the depth of that view and return it in the renderer's own raw form: the cost a benchmark measures.

        The same work for every renderer: drawing one frame, without the conversion
        to a ``Frame``. Only its cost is comparable; the return value's type is the
        renderer's own (use ``render`` for depth in metres).
        """

    def close(self) -> None:
        """Free what the renderer holds (never the world)."""


@dataclass(frozen=True)
class RendererSpec:
    """One entry of ``RENDERERS``."""

    target: str | type[Renderer]
    """``"package.module:Class"``, imported on lookup, or the class itself."""
    summary: str
    """What it is, in a few words, for ``--help``."""


RENDERERS: dict[str, RendererSpec] = {
    "tiny": RendererSpec("skena_bench.sim.camera:TinyCamera", "PyBullet CPU, the reference"),
    "egl": RendererSpec("skena_bench.sim.camera:EGLCamera", "PyBullet GPU"),
    "fast": RendererSpec("skena_bench.sim.fast_render:FastDepthCamera", "column ray caster, depth only"),
    "embree": RendererSpec("skena_bench.sim.embree_render:EmbreeCamera", "Embree CPU ray caster, any scene, RGB-D"),
}
"""Renderer name -> where its class lives."""
RENDERER_NAMES = tuple(RENDERERS)
"""The names of the renderers shipped in ``RENDERERS``."""


def renderer_class(name: str) -> type[Renderer]:
    """The renderer class registered as ``name`` (importing its module now); an ``InvalidArgument`` (a ValueError)
    listing the names for an unknown one."""
    if name not in RENDERERS:
        hint = did_you_mean(name, RENDERERS)
        raise InvalidArgument(f"unknown renderer {name!r}.{hint} Choose one of {', '.join(RENDERERS)}")
    target = RENDERERS[name].target
    if not isinstance(target, str):
        return target
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)


def make_renderer(name: str, world: World, config: CameraConfig) -> Renderer:
    """The renderer ``name`` on ``world``'s scene with ``config``'s intrinsics; a ValueError if it cannot draw it."""
    cls = renderer_class(name)
    cls.check_scene(world.scene)
    return cls(world, config)


def renderer_help() -> str:
    """One line naming every renderer with its summary, for ``--help``."""
    return ", ".join(f"{name} ({spec.summary})" for name, spec in RENDERERS.items())
