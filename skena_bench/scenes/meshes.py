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


FLOOR_STYLES = ("quad", "fan", "strip", "duplicated")
"""Ways ``floor_triangles`` cuts a floor, as real models do."""


def floor_triangles(bounds: tuple[float, float, float, float], style: str) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) of a floor at z = 0 over ``bounds``, facing up, cut as ``style`` (``FLOOR_STYLES``):
    ``quad`` two triangles; ``fan`` from the centre to 40 points along the edges; ``strip`` a 9 x 7 lattice of
    quads with shared edges; ``duplicated`` that strip twice plus a second, overlapping, offset strip."""
    x0, y0, x1, y1 = bounds
    if style == "quad":
        v = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], float)
        return v, np.array([[0, 1, 2], [0, 2, 3]])
    if style == "fan":
        t = np.linspace(0, 1, 11)[:-1]
        edge = np.concatenate([np.stack([x0 + t * (x1 - x0), np.full_like(t, y0)], 1),
                               np.stack([np.full_like(t, x1), y0 + t * (y1 - y0)], 1),
                               np.stack([x1 - t * (x1 - x0), np.full_like(t, y1)], 1),
                               np.stack([np.full_like(t, x0), y1 - t * (y1 - y0)], 1)])  # fmt: skip
        v = np.vstack([[(x0 + x1) / 2, (y0 + y1) / 2], edge])
        n = len(edge)
        faces = np.array([[0, 1 + i, 1 + (i + 1) % n] for i in range(n)])
        return np.column_stack([v, np.zeros(len(v))]), faces
    if style not in FLOOR_STYLES:
        raise ValueError(f"floor style {style!r}; give one of {', '.join(FLOOR_STYLES)}")
    xs, ys = np.linspace(x0, x1, 10), np.linspace(y0, y1, 8)
    gx, gy = np.meshgrid(xs, ys)
    v = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    idx = np.arange(gx.size).reshape(gx.shape)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    if style == "strip":
        return v, faces
    shifted = v + [0.37 * (xs[1] - xs[0]), 0.41 * (ys[1] - ys[0]), 0.0]
    keep = (shifted[:, 0] <= x1) & (shifted[:, 1] <= y1)
    inner = faces[keep[faces].all(axis=1)]
    return np.vstack([v, shifted]), np.concatenate([faces, faces[::-1], inner + len(v)])


def floor_rectangles(scene: Scene, under_walls: float = 0.1) -> list[tuple[float, float, float, float]]:
    """Where a scene's floor lies: each room's bounding rectangle grown by ``under_walls`` (so that the floor runs
    under the walls and through the doorways between rooms), within the scene's bounds; the bounds for a scene
    without rooms. A floor over the whole bounds would overhang the walls of an apartment with a corner cut away,
    navigable floor outside it that its box scene does not have."""
    x0, y0, x1, y1 = scene.bounds()
    if not scene.rooms:
        return [(x0, y0, x1, y1)]
    out = []
    for room in scene.rooms:
        xy = np.asarray(room.polygon)
        (a, b), (c, d) = xy.min(axis=0) - under_walls, xy.max(axis=0) + under_walls
        out.append((max(float(a), x0), max(float(b), y0), min(float(c), x1), min(float(d), y1)))
    return out


def _box_triangles(box: Box) -> tuple[np.ndarray, np.ndarray]:
    """(8, 3) corners and (12, 3) outward-facing triangles of a box."""
    import trimesh

    mesh = trimesh.creation.box(bounds=[[box.x0, box.y0, box.z0], [box.x1, box.y1, box.z1]])
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def scene_boxes(scene: Scene, floor: bool = True, ceiling: bool = False) -> list[Box]:
    """The scene's walls and obstacles, plus a floor slab under its rooms (``floor_rectangles``) and a ceiling slab
    over its bounds, when asked."""
    boxes = [*scene.walls, *scene.obstacles]
    x0, y0, x1, y1 = scene.bounds()
    if floor:
        boxes += [Box(a, b, -FLOOR_THICKNESS, c, d, 0.0, color=(0.6, 0.55, 0.5), label="floor")
                  for a, b, c, d in floor_rectangles(scene)]  # fmt: skip
    if ceiling:
        h = scene.ceiling_height
        boxes.append(Box(x0, y0, h, x1, y1, h + FLOOR_THICKNESS, color=scene.ceiling_color, label="ceiling"))
    return boxes


def scene_trimesh(scene: Scene, floor: bool | str = True, ceiling: bool = False) -> trimesh.Trimesh:
    """One triangle mesh (z up, metres) of every box of ``scene``, each face coloured as its box. ``floor``: True
    for a floor slab (a box), False for none, or a ``FLOOR_STYLES`` name for a floor surface of triangles cut so."""
    import trimesh

    if isinstance(floor, str):
        boxes = scene_trimesh(scene, floor=False, ceiling=ceiling)
        parts = [floor_triangles(rectangle, floor) for rectangle in floor_rectangles(scene)]
        offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
        v = np.concatenate([v for v, _ in parts])
        f = np.concatenate([f + o for (_, f), o in zip(parts, offsets)])
        surface = trimesh.Trimesh(v, f, process=False)
        surface.visual = trimesh.visual.ColorVisuals(surface, face_colors=np.tile([153, 140, 128, 255], (len(f), 1)))
        return trimesh.util.concatenate([boxes, surface])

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


def export_scene(
    scene: Scene, path: str | Path, up: str = "z", floor: bool | str = True, ceiling: bool = False
) -> Path:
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
