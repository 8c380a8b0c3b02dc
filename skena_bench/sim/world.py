"""The PyBullet world of one scene: static colliders, the agent's cylinder, collision queries.

One ``BulletClient`` in DIRECT mode per world, never the global ``pybullet`` state,
so several worlds can live in one process. Static bodies are built once per scene
and reused for every episode in it.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from skena_bench.config import TaskConfig
from skena_bench.scenes.types import Box, Scene
from skena_bench.sim._bullet import connect_direct, pybullet

MAX_COMPOUND_SHAPES = 16
"""Children PyBullet keeps in one compound collision shape (its MAX_COMPOUND_COLLISION_SHAPES); more are dropped."""
_CONTACT_TOLERANCE = 1e-4
"""Penetrations shallower than this (metres) are numerical noise, not collisions."""
_FLOOR_THICKNESS = 0.02


class World:
    """A scene loaded into its own PyBullet client, with the agent's body in it."""

    def __init__(
        self,
        scene: Scene,
        task: TaskConfig | None = None,
        visuals: bool = True,
        prepare: Callable[[Any], None] | None = None,
        reuse: World | None = None,
    ):
        """``visuals``: build the coloured visual bodies PyBullet's cameras draw; ``prepare(client)`` runs on the
        new client before any body is built (a renderer's ``prepare_client``). ``reuse``: a world no longer
        needed, built with the same ``prepare``, whose client is emptied and taken over (connecting a new
        PyBullet client costs about 15 ms, emptying one almost nothing); it is closed afterwards."""
        self.scene = scene
        self.task = task or TaskConfig()
        self.prepared_by = prepare
        """The ``prepare`` the world was built with (a renderer can check it was its own)."""
        if reuse is not None and reuse.client is not None and reuse.prepared_by is prepare:
            self.client, reuse.client = reuse.client, None
            self.client.resetSimulation()
        else:
            self.client = connect_direct()
            self.client.configureDebugVisualizer(pybullet.COV_ENABLE_GUI, 0)
            if prepare is not None:
                prepare(self.client)
        self._static_body = self._build_colliders()
        if visuals:  # only PyBullet's own cameras need them; the fast renderer reads the Scene
            self._build_visuals()
        self.agent_body = self._build_agent()
        # A move that stays inside surely-free cells cannot collide, so PyBullet is asked only about
        # moves that come near something.
        self._grid = scene.navigability(self.task.agent_radius, self.task.grid_cell, self.task.agent_height)

    # -- building ------------------------------------------------------
    def _build_colliders(self) -> int:
        """Static bodies holding every wall, obstacle and mesh as collision shapes (boxes in compounds of 16)."""
        c = self.client
        boxes = (*self.scene.walls, *self.scene.obstacles)
        shape_ids = []
        # PyBullet keeps at most MAX_COMPOUND_SHAPES children of a compound shape and silently drops the rest
        # (they neither collide nor show up in getClosestPoints), so the boxes go in compounds of that many.
        for start in range(0, len(boxes), MAX_COMPOUND_SHAPES):
            chunk = boxes[start : start + MAX_COMPOUND_SHAPES]
            shape_ids.append(
                c.createCollisionShapeArray(
                    shapeTypes=[pybullet.GEOM_BOX] * len(chunk),
                    halfExtents=[b.half_extents for b in chunk],
                    collisionFramePositions=[b.center for b in chunk],
                )
            )
        for mesh in self.scene.meshes:
            shape_ids.append(
                c.createCollisionShape(
                    pybullet.GEOM_MESH,
                    vertices=mesh.vertices.tolist(),
                    indices=mesh.faces.reshape(-1).tolist(),
                    flags=pybullet.GEOM_FORCE_CONCAVE_TRIMESH,
                )
            )
        bodies = [c.createMultiBody(baseMass=0, baseCollisionShapeIndex=sid) for sid in shape_ids]
        for body in bodies:
            _hide(c, body)
        self._collider_bodies = bodies
        return bodies[0] if bodies else -1

    def _visual_box(self, box: Box) -> None:
        c = self.client
        vid = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=box.half_extents, rgbaColor=(*box.color, 1.0))
        c.createMultiBody(baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=vid, basePosition=box.center)

    def _build_visuals(self) -> None:
        """Coloured visual-only bodies: walls, furniture, per-room floors, the ceiling."""
        scene = self.scene
        for box in (*scene.walls, *scene.obstacles):
            self._visual_box(box)
        for room in scene.rooms:
            xs = [p[0] for p in room.polygon]
            ys = [p[1] for p in room.polygon]
            if len(room.polygon) == 4 and len(set(xs)) == 2 and len(set(ys)) == 2:
                self._visual_box(
                    Box(
                        min(xs),
                        min(ys),
                        -_FLOOR_THICKNESS,
                        max(xs),
                        max(ys),
                        0.0,
                        color=room.floor_color,
                        label="floor",
                    )
                )
        x0, y0, x1, y1 = scene.bounds()
        if not any(len(r.polygon) == 4 for r in scene.rooms):
            self._visual_box(Box(x0, y0, -_FLOOR_THICKNESS, x1, y1, 0.0, color=(0.6, 0.55, 0.5), label="floor"))
        self._visual_box(
            Box(
                x0,
                y0,
                scene.ceiling_height,
                x1,
                y1,
                scene.ceiling_height + _FLOOR_THICKNESS,
                color=scene.ceiling_color,
                label="ceiling",
            )
        )
        c = self.client
        for mesh in scene.meshes:
            vid = c.createVisualShape(
                pybullet.GEOM_MESH,
                vertices=mesh.vertices.tolist(),
                indices=mesh.faces.reshape(-1).tolist(),
                rgbaColor=(*mesh.color, 1.0),
            )
            c.createMultiBody(baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=vid)

    def _build_agent(self) -> int:
        t = self.task
        cid = self.client.createCollisionShape(pybullet.GEOM_CYLINDER, radius=t.agent_radius, height=t.agent_height)
        # Lifted a hair off the floor so touching the floor plane is never a contact.
        self._agent_z = t.agent_height / 2 + 0.01
        body = self.client.createMultiBody(baseMass=0, baseCollisionShapeIndex=cid, basePosition=(0, 0, -10))
        _hide(self.client, body)
        return body

    # -- queries -------------------------------------------------------
    def collides(self, x: float, y: float) -> bool:
        """Whether the agent's cylinder centred at (x, y) overlaps any static geometry."""
        c = self.client
        c.resetBasePositionAndOrientation(self.agent_body, (x, y, self._agent_z), (0, 0, 0, 1))
        for body in self._collider_bodies:
            for point in c.getClosestPoints(self.agent_body, body, distance=0.0):
                if point[8] < -_CONTACT_TOLERANCE:
                    return True
        return False

    def path_collides(self, x0: float, y0: float, x1: float, y1: float, substep: float = 0.05) -> bool:
        """Whether a straight move from (x0, y0) to (x1, y1) touches geometry anywhere along it."""
        n = max(1, math.ceil(math.hypot(x1 - x0, y1 - y0) / substep))
        points = [(x0 + (x1 - x0) * k / n, y0 + (y1 - y0) * k / n) for k in range(1, n + 1)]
        return any(not self._grid.is_surely_free(x, y) and self.collides(x, y) for x, y in points)

    def close(self) -> None:
        """Disconnect the PyBullet client."""
        if getattr(self, "client", None) is not None:
            with contextlib.suppress(pybullet.error):
                self.client.disconnect()
            self.client = None

    def __del__(self) -> None:
        self.close()


def _hide(client, body: int) -> None:
    """Make a collision-only body invisible: PyBullet's renderers otherwise draw its collision shapes in grey."""
    client.changeVisualShape(body, -1, rgbaColor=(0, 0, 0, 0))


def clearance(scene: Scene, x: float, y: float) -> float:
    """Exact horizontal distance from (x, y) to the nearest box footprint (for tests and checks)."""
    best = np.inf
    for b in (*scene.walls, *scene.obstacles):
        dx = max(b.x0 - x, 0.0, x - b.x1)
        dy = max(b.y0 - y, 0.0, y - b.y1)
        best = min(best, math.hypot(dx, dy))
    return float(best)
