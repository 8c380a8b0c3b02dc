"""Box scenes as triangle meshes: exporting a procedural apartment to ``.glb``/``.obj``, and mesh scenes for tests.

``scene_trimesh`` gives one ``trimesh.Trimesh`` of a scene's boxes (and a floor slab, so that an importer finds the
floor as a real scan has one), with per-face colours; ``export_scene`` writes it in any format trimesh writes;
``mesh_scene`` is the same scene made of ``Mesh`` objects instead of boxes (one per colour), which every renderer
and the PyBullet world take as an imported scene.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from skena_bench.scenes.types import Box, Mesh, Scene

if TYPE_CHECKING:
    import trimesh

FLOOR_THICKNESS = 0.05
"""Thickness of the floor slab under a scene (its top at z = 0)."""


def _box_triangles(box: Box) -> tuple[np.ndarray, np.ndarray]:
    """(8, 3) corners and (12, 3) outward-facing triangles of a box."""
    import trimesh

    mesh = trimesh.creation.box(bounds=[[box.x0, box.y0, box.z0], [box.x1, box.y1, box.z1]])
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def scene_boxes(scene: Scene, floor: bool = True, ceiling: bool = False) -> list[Box]:
    """The scene's walls and obstacles, plus a floor slab over its bounds (and a ceiling slab) when asked."""
    boxes = [*scene.walls, *scene.obstacles]
    x0, y0, x1, y1 = scene.bounds()
    if floor:
        boxes.append(Box(x0, y0, -FLOOR_THICKNESS, x1, y1, 0.0, color=(0.6, 0.55, 0.5), label="floor"))
    if ceiling:
        h = scene.ceiling_height
        boxes.append(Box(x0, y0, h, x1, y1, h + FLOOR_THICKNESS, color=scene.ceiling_color, label="ceiling"))
    return boxes


def scene_trimesh(scene: Scene, floor: bool = True, ceiling: bool = False) -> trimesh.Trimesh:
    """One triangle mesh (z up, metres) of every box of ``scene``, each face coloured as its box."""
    import trimesh

    vertices, faces, colors = [], [], []
    offset = 0
    for box in scene_boxes(scene, floor, ceiling):
        v, f = _box_triangles(box)
        vertices.append(v)
        faces.append(f + offset)
        colors.append(np.tile([*(np.asarray(box.color) * 255).round(), 255], (len(f), 1)))
        offset += len(v)
    mesh = trimesh.Trimesh(np.concatenate(vertices), np.concatenate(faces), process=False)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=np.concatenate(colors).astype(np.uint8))
    return mesh


def export_scene(scene: Scene, path: str | Path, up: str = "z", floor: bool = True, ceiling: bool = False) -> Path:
    """Write ``scene``'s boxes as a mesh file (format from the suffix: .glb, .obj, .ply ...), with ``up`` as its up
    axis (``y`` as glTF files have it: x stays, the scene's z becomes y and its y becomes -z)."""
    mesh = scene_trimesh(scene, floor, ceiling)
    if up == "y":
        rotate = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=float)
        mesh.apply_transform(rotate)
    elif up != "z":
        raise ValueError(f"up={up!r}; give 'y' or 'z'")
    path = Path(path)
    mesh.export(path)
    return path


def mesh_scene(scene: Scene, floor: bool = True) -> Scene:
    """``scene`` with its boxes turned into triangle meshes (one ``Mesh`` per colour), rooms and ceiling kept."""
    groups: dict[tuple[float, float, float], list[Box]] = {}
    for box in scene_boxes(scene, floor):
        groups.setdefault(box.color, []).append(box)
    meshes = []
    for color, boxes in groups.items():
        parts = [_box_triangles(b) for b in boxes]
        offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
        vertices = np.concatenate([v for v, _ in parts])
        faces = np.concatenate([f + o for (_, f), o in zip(parts, offsets)])
        meshes.append(Mesh(vertices, faces, color=color, label=boxes[0].label))
    return Scene(
        name=scene.name,
        rooms=scene.rooms,
        meshes=tuple(meshes),
        ceiling_height=scene.ceiling_height,
        ceiling_color=scene.ceiling_color,
        source={**scene.source, "as_meshes": True},
    )
