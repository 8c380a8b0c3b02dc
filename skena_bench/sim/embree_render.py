"""Depth and RGB of any scene (boxes and triangle meshes) by ray casting with Intel Embree, through ``embreex``.

Every triangle the TinyRenderer would draw goes into one Embree scene, built once per world:
the scene's meshes, each wall and obstacle box as 12 triangles, and the floor and ceiling
slabs exactly as ``World`` builds them for PyBullet's cameras. A frame is one ray per pixel,
through the point of the image plane where PyBullet's TinyRenderer samples that pixel (see
``pixel_offsets``), and its first hit: the ray's direction has a unit component along the
optical axis, so Embree's hit distance is the z-depth itself. Rays start on the near plane
(as the rasteriser clips there) and end at ``max_depth`` (every farther hit reads
``max_depth`` anyway); a ray that hits nothing reads ``max_depth``. Like the TinyRenderer,
it culls back faces: a ray that meets a triangle from behind (its winding turned away from
the camera) goes on through it.

RGB follows the TinyRenderer's shader (bullet3's ``TinyRenderer.cpp``): a colour channel
``c = int(255 * colour)`` comes out as ``min(int((AMBIENT + DIFFUSE * max(n.l, 0) + SPECULAR
* max(r_z, 0) ** 2) * c), 255)``, with l towards ``LIGHT_DIRECTION``, r the light reflected
about the normal n and r_z its world z (the TinyRenderer's specular term does not depend on
the view). The normal is a box face's own; on a mesh it is what PyBullet gives a mesh made
from vertices without normals: each vertex's normalised position, interpolated over the
triangle. Pixels agree with the TinyRenderer's to one grey level but where the two pick
different ones of coplanar faces (a mesh floor on the world's floor slabs, wall boxes that end
flush); see docs/embree_renderer.md.

``embreex`` (``pip install embreex``, or the ``mesh`` extra) is imported only when this
renderer is used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from skena_bench.config import CameraConfig
from skena_bench.errors import InvalidArgument
from skena_bench.scenes.types import Box, Scene
from skena_bench.sim.renderer import Frame

if TYPE_CHECKING:
    from skena_bench.sim.world import World

NEAR_PLANE = 0.05
"""The TinyRenderer's near clipping plane, metres (``skena_bench.sim.camera.NEAR_PLANE``): nearer geometry is not
drawn (it never comes this near the agent's camera)."""
FAR_PLANE = 20.0
"""The TinyRenderer's far clipping plane, metres: how far RGB rays go (depth rays stop at ``max_depth``)."""
FLOOR_THICKNESS = 0.02
"""Thickness of the floor and ceiling slabs ``World`` adds for PyBullet's cameras (``world._FLOOR_THICKNESS``)."""
DEFAULT_FLOOR_COLOR = (0.6, 0.55, 0.5)
"""Colour of the floor ``World`` lays under a scene without rectangular rooms."""
LIGHT_DIRECTION = (0.3, 0.4, 1.0)
"""The light direction the PyBullet cameras pass to ``getCameraImage`` (towards the light, world frame)."""
AMBIENT, DIFFUSE, SPECULAR, SHININESS = 0.6, 0.35, 0.05, 2.0
"""The TinyRenderer's light coefficients (PyBullet's defaults) and the specular exponent of its default texture."""
BACKGROUND = (255, 255, 255)
"""RGB of a ray that hits nothing within the far plane (the TinyRenderer's clear colour)."""
MAX_LAYERS = 16
"""Back faces a ray goes through at most before it reads as hitting nothing."""
_STEP = 1e-4
"""How far past a back face a ray starts again, metres."""

# The 12 outward-facing triangles of a box over its 8 corners, corner k = (x[k & 1], y[k >> 1 & 1], z[k >> 2]).
_BOX_FACES = np.array([[0, 2, 3], [0, 3, 1], [4, 5, 7], [4, 7, 6], [0, 1, 5], [0, 5, 4],
                       [2, 6, 7], [2, 7, 3], [0, 4, 6], [0, 6, 2], [1, 3, 7], [1, 7, 5]])  # fmt: skip


def _embreex() -> tuple[Any, Any]:
    """embreex's (rtcore_scene, TriangleMesh), or an ``InvalidArgument`` saying how to install it."""
    try:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
    except ImportError as exc:
        raise InvalidArgument(
            "renderer='embree' needs Intel Embree's Python bindings: pip install embreex "
            "(or pip install skena-bench[mesh]); or use renderer='tiny'"
        ) from exc
    return rtcore_scene, TriangleMesh


def drawn_boxes(scene: Scene) -> list[Box]:
    """Every box PyBullet's cameras draw for ``scene``, as ``World`` builds its visuals: the walls and obstacles,
    a floor slab under each rectangular room (or one under the scene's bounds when no room has four corners),
    and a ceiling slab over the bounds at ``scene.ceiling_height``."""
    boxes = [*scene.walls, *scene.obstacles]
    for room in scene.rooms:
        xs = [p[0] for p in room.polygon]
        ys = [p[1] for p in room.polygon]
        if len(room.polygon) == 4 and len(set(xs)) == 2 and len(set(ys)) == 2:
            boxes.append(Box(min(xs), min(ys), -FLOOR_THICKNESS, max(xs), max(ys), 0.0, room.floor_color, "floor"))
    x0, y0, x1, y1 = scene.bounds()
    if not any(len(r.polygon) == 4 for r in scene.rooms):
        boxes.append(Box(x0, y0, -FLOOR_THICKNESS, x1, y1, 0.0, DEFAULT_FLOOR_COLOR, "floor"))
    h = scene.ceiling_height
    boxes.append(Box(x0, y0, h, x1, y1, h + FLOOR_THICKNESS, scene.ceiling_color, "ceiling"))
    return boxes


@dataclass(frozen=True)
class Triangles:
    """Every triangle PyBullet's cameras draw for a scene, with what the TinyRenderer shades it by."""

    vertices: np.ndarray
    """(N, 3) float64 positions, metres."""
    faces: np.ndarray
    """(M, 3) int64 vertex indices; the winding gives the front side."""
    colors: np.ndarray
    """(M, 3) RGB in [0, 1]."""
    normals: np.ndarray
    """(M, 3, 3) float32 unit normal at each corner of each triangle, as the TinyRenderer shades it."""
    labels: np.ndarray
    """(M,) str: the label of each triangle's box or mesh ("wall", "floor", "ceiling", "bed", ...)."""


def scene_triangles(scene: Scene) -> Triangles:
    """The boxes of ``drawn_boxes`` (12 triangles each, a face's normal at its corners), then the meshes (each
    vertex's normalised position at it: PyBullet's normals for a mesh given without any)."""
    boxes = drawn_boxes(scene)
    lo = np.array([(b.x0, b.y0, b.z0) for b in boxes], dtype=np.float64)
    hi = np.array([(b.x1, b.y1, b.z1) for b in boxes], dtype=np.float64)
    corner = np.arange(8)
    pick = np.stack([corner & 1, corner >> 1 & 1, corner >> 2], axis=1).astype(bool)  # (8, 3): hi where True
    box_vertices = np.where(pick[None], hi[:, None], lo[:, None]).reshape(-1, 3)
    box_faces = (_BOX_FACES[None] + 8 * np.arange(len(boxes))[:, None, None]).reshape(-1, 3)
    vertices, faces = [box_vertices], [box_faces]
    colors = [np.repeat(np.array([b.color for b in boxes], dtype=np.float64), len(_BOX_FACES), axis=0)]
    labels = [np.repeat(np.array([b.label for b in boxes]), len(_BOX_FACES))]
    normals = [np.repeat(_unit(_face_normals(box_vertices, box_faces))[:, None], 3, axis=1)]
    offset = len(box_vertices)
    for mesh in scene.meshes:
        vertices.append(mesh.vertices)
        faces.append(mesh.faces + offset)
        colors.append(np.tile(np.asarray(mesh.color, dtype=np.float64), (len(mesh.faces), 1)))
        normals.append(_unit(mesh.vertices)[mesh.faces])
        labels.append(np.full(len(mesh.faces), mesh.label))
        offset += len(mesh.vertices)
    return Triangles(np.concatenate(vertices), np.concatenate(faces), np.concatenate(colors),
                     np.concatenate(normals).astype(np.float32), np.concatenate(labels))  # fmt: skip


def _face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(M, 3) cross(v1 - v0, v2 - v0) of each triangle: its front side's normal, not normalised."""
    tri = vertices[faces]
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


def _unit(vectors: np.ndarray) -> np.ndarray:
    """Rows scaled to length 1; a zero row becomes (1, 0, 0), as Bullet's ``safeNormalize`` makes it."""
    length = np.linalg.norm(vectors, axis=1, keepdims=True)
    return np.where(length > 1e-12, vectors / np.maximum(length, 1e-12), np.array([1.0, 0.0, 0.0]))


def shade(base: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """uint8 RGB, as the TinyRenderer lights them, of pixels of uint8 colours ``base`` (..., 3) (``int(255 *
    colour)``) whose surfaces have the unit ``normals`` (..., 3)."""
    light = np.asarray(LIGHT_DIRECTION, dtype=np.float32) / np.float32(np.linalg.norm(LIGHT_DIRECTION))
    nl = normals @ light
    rz = 2 * nl * normals[..., 2] - light[2]  # z of the light reflected about the normal (a unit vector)
    k = AMBIENT + DIFFUSE * np.maximum(nl, 0) + SPECULAR * np.maximum(rz, 0) ** SHININESS
    return np.minimum(np.floor(k[..., None] * base), 255).astype(np.uint8)


def pixel_offsets(config: CameraConfig) -> tuple[np.ndarray, np.ndarray]:
    """Image-plane offsets (right, up), in focal lengths, of the ray of each pixel, row by row from the top row,
    as two float32 arrays of ``image_height * width``.

    PyBullet's TinyRenderer maps the projection's normalised coordinates [-1, 1] onto [0, W] x [0, H] and samples
    pixel (column u, buffer row j) at the integer point (u, j), then hands the buffer back top row first: image
    row v is buffer row H - 1 - v. Its pixel (v, u) therefore looks through (u - W / 2, H / 2 - 1 - v) pixels
    from the optical axis, with the focal length ``(H / 2) / tan(vfov / 2)`` of ``computeProjectionMatrixFOV``
    (vertical FOV and aspect), which equals ``config.focal_length_px``. (Rays through the pixel centres,
    half a pixel further on, leave 8 % of the pixels more than 3 cm off the TinyRenderer's depth at 128 px.)
    """
    f = (config.image_height / 2) / math.tan(math.radians(config.vfov_degrees) / 2)
    right = (np.arange(config.width) - config.width / 2) / f
    up = (config.image_height / 2 - 1 - np.arange(config.image_height)) / f
    a, s = np.meshgrid(right, up)
    return a.astype(np.float32).ravel(), s.astype(np.float32).ravel()


class EmbreeCamera:
    """Depth and RGB of any scene (boxes and meshes) by Embree ray casting; a ``Renderer``."""

    supports_rgb = True
    needs_world_visuals = False  # it reads the Scene's triangles, not PyBullet's bodies

    def __init__(self, world: World, config: CameraConfig):
        rtcore_scene, triangle_mesh = _embreex()
        self.config = config
        tris = scene_triangles(world.scene)
        # Embree works in float32: coordinates relative to the scene's middle keep their error near 1e-6 m.
        self._shift = (tris.vertices.min(axis=0) + tris.vertices.max(axis=0)) / 2
        self._scene = rtcore_scene.EmbreeScene()
        triangle_mesh(self._scene, (tris.vertices - self._shift).astype(np.float32), tris.faces.astype(np.int32))
        self.triangles = len(tris.faces)
        """How many triangles the Embree scene holds."""
        self._base = np.floor(255 * tris.colors).astype(np.float32)
        self._normals = tris.normals
        self._right, self._up = pixel_offsets(config)
        n = len(self._right)
        self._directions = np.empty((n, 3), dtype=np.float32)
        self._origins = np.empty((n, 3), dtype=np.float32)

    @staticmethod
    def prepare_client(client) -> None:
        """The ray caster reads the Scene, not the PyBullet client: nothing to load."""

    @staticmethod
    def check_scene(scene: Scene) -> None:
        """Embree draws every scene, boxes and meshes alike; an ``InvalidArgument`` only when embreex is missing."""
        _embreex()

    def _cast(self, x: float, y: float, yaw: float, reach: float) -> dict[str, np.ndarray]:
        """The first front faces the pixels' rays from (x, y) at the camera height facing ``yaw`` meet within
        ``reach`` of the near plane, as Embree reports hits: ``primID`` (-1: none), ``tfar`` (the z-depth past
        the near plane), barycentric ``u`` and ``v``."""
        c, s = math.cos(yaw), math.sin(yaw)
        d = self._directions
        # forward (c, s, 0) + right (s, -c, 0) * a + up (0, 0, 1) * s: a unit forward part, so t is the z-depth.
        np.multiply(self._right, s, out=d[:, 0])
        d[:, 0] += c
        np.multiply(self._right, -c, out=d[:, 1])
        d[:, 1] += s
        d[:, 2] = self._up
        eye = (np.array([x, y, self.config.height]) - self._shift).astype(np.float32)
        o = np.multiply(d, NEAR_PLANE, out=self._origins)
        o += eye
        # Embree writes each hit's distance into the array of ray lengths: a fresh one every cast.
        hit = self._scene.run(o, d, dists=np.full(len(d), reach, dtype=np.float32), output=1)
        back = np.flatnonzero(np.einsum("ij,ij->i", hit["Ng"], d) > 0)  # Ng: cross(v1 - v0, v2 - v0)
        for _ in range(MAX_LAYERS):
            back = back[hit["primID"][back] >= 0]
            if not len(back):
                break
            start = hit["tfar"][back] + _STEP
            more = self._scene.run(o[back] + start[:, None] * d[back], d[back],
                                   dists=np.maximum(reach - start, 0).astype(np.float32), output=1)  # fmt: skip
            for key in ("primID", "u", "v", "Ng"):
                hit[key][back] = more[key]
            hit["tfar"][back] = start + more["tfar"]
            back = back[np.einsum("ij,ij->i", more["Ng"], d[back]) > 0]
        if len(back):
            hit["primID"][back] = -1
        return hit

    def _depth(self, hit: dict[str, np.ndarray]) -> np.ndarray:
        cfg = self.config
        depth = np.where(hit["primID"] >= 0, hit["tfar"] + NEAR_PLANE, cfg.max_depth)
        np.clip(depth, cfg.min_depth, cfg.max_depth, out=depth)
        return depth.astype(np.float32, copy=False).reshape(cfg.image_height, cfg.width, 1)

    def render_raw(self, x: float, y: float, yaw: float) -> np.ndarray:
        """One frame's z-depth in metres clipped to the task's range, float32 (H, W, 1): the cost a benchmark
        measures."""
        return self._depth(self._cast(x, y, yaw, self.config.max_depth - NEAR_PLANE))

    def render(self, x: float, y: float, yaw: float, rgb: bool = False) -> Frame:
        """Depth in metres clipped per the task (and RGB when asked), as a ``Frame``."""
        if not rgb:
            return Frame(depth=self.render_raw(x, y, yaw), rgb=None)
        hit = self._cast(x, y, yaw, FAR_PLANE - NEAR_PLANE)
        prim = hit["primID"]
        seen = np.flatnonzero(prim >= 0)
        p, u, v = prim[seen], hit["u"][seen, None], hit["v"][seen, None]
        corners = self._normals[p]
        normals = _unit((1 - u - v) * corners[:, 0] + u * corners[:, 1] + v * corners[:, 2])
        colors = np.empty((len(prim), 3), dtype=np.uint8)
        colors[:] = BACKGROUND
        colors[seen] = shade(self._base[p], normals.astype(np.float32))
        cfg = self.config
        return Frame(depth=self._depth(hit), rgb=colors.reshape(cfg.image_height, cfg.width, 3))

    def triangle_ids(self, x: float, y: float, yaw: float) -> np.ndarray:
        """int32 (H, W): the index in ``scene_triangles(scene).faces`` of the triangle each pixel sees (within
        the far plane), -1 where it sees nothing."""
        cfg = self.config
        return self._cast(x, y, yaw, FAR_PLANE - NEAR_PLANE)["primID"].reshape(cfg.image_height, cfg.width)

    def close(self) -> None:
        """Drop the Embree scene."""
        self._scene = None
