"""The PyBullet worlds an env keeps: ``WorldCache``, the world and renderer of each scene it used last."""

from __future__ import annotations

from collections import OrderedDict

from skena_bench.config import TaskConfig
from skena_bench.scenes.types import Scene
from skena_bench.sim.renderer import Renderer, make_renderer, renderer_class
from skena_bench.sim.world import World

WORLDS_KEPT = 8
"""Scenes whose PyBullet world and renderer an env keeps, least recently used out first (a world of a
procedural scene holds about 30 MB, most of it the PyBullet client, which the next world reuses)."""


class WorldCache:
    """The PyBullet world and renderer of each of the ``WORLDS_KEPT`` scenes an env used last (a train split moves
    between 60 scenes; building a world costs 15-45 ms), the least recently used giving up its client first."""

    def __init__(self, renderer: str, task: TaskConfig):
        self.renderer, self.task = renderer, task
        self.renderer_class = renderer_class(renderer)
        self.kept: OrderedDict[str, tuple[World, Renderer]] = OrderedDict()
        self.limit = WORLDS_KEPT
        """Pairs kept (a worker's lockstep envs keep fewer: they move through the same scenes together)."""

    def pair(self, scene: Scene) -> tuple[World, Renderer]:
        """``scene``'s world and renderer, built unless kept; a scene the renderer cannot draw is refused first."""
        key = scene.content_hash()
        if key not in self.kept:
            self.renderer_class.check_scene(scene)
            evicted = None
            if len(self.kept) >= self.limit:  # the least recently used pair gives up its PyBullet client
                evicted, old_renderer = self.kept.popitem(last=False)[1]
                old_renderer.close()
            cls = self.renderer_class
            world = World(scene, self.task, visuals=cls.needs_world_visuals, prepare=cls.prepare_client, reuse=evicted)
            if evicted is not None:
                evicted.close()
            try:
                renderer = make_renderer(self.renderer, world, self.task.camera)
            except BaseException:
                world.close()
                raise
            self.kept[key] = (world, renderer)
        self.kept.move_to_end(key)
        return self.kept[key]

    def world(self, scene: Scene) -> World:
        """``scene``'s kept world (a train episode drawn on demand is checked in it)."""
        return self.pair(scene)[0]

    def close(self) -> None:
        """Free every kept world and renderer."""
        while self.kept:
            world, renderer = self.kept.popitem()[1]
            renderer.close()
            world.close()
