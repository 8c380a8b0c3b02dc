"""Rasterise a scene at agent height into an occupancy grid and a navigability grid."""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Protocol, TypeVar

import cv2
import numpy as np
from scipy import ndimage

from skena_bench.config import TaskConfig

_TASK = TaskConfig()

T = TypeVar("T")
FLOOR_CLEARANCE = 0.02
"""Geometry lying entirely below this height (floor tiles, rugs) does not block the agent."""


class SceneGeometry(Protocol):
    """What a grid is rasterised from: a ``scenes.types.Scene``, as this module reads it (it does not import the
    type, whose ``navigability`` calls this module)."""

    @property
    def walls(self) -> Sequence[Any]:
        """Boxes (``x0, y0, z0, x1, y1, z1``)."""

    @property
    def obstacles(self) -> Sequence[Any]:
        """Boxes, as ``walls``."""

    @property
    def meshes(self) -> Sequence[Any]:
        """Triangle meshes (``vertices``, ``faces``)."""

    @property
    def rooms(self) -> Sequence[Any]:
        """Rooms (``id``, ``polygon``)."""

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the geometry."""


@dataclass(frozen=True, eq=False)
class NavGrid:
    """A top-down grid over a scene. Row index is y, column index is x.

    Cell ``(row, col)`` covers ``[x0 + col*cell, x0 + (col+1)*cell) x [y0 + row*cell, ...)``.
    """

    x0: float
    y0: float
    cell: float
    radius: float
    """Agent radius the free space was eroded by."""
    occupied: np.ndarray
    """bool (H, W): the cell overlaps geometry at agent height, or lies outside every room."""
    navigable: np.ndarray
    """bool (H, W): an agent centred in the cell touches nothing."""
    clearance: np.ndarray
    """float32 (H, W): a lower bound on the distance from the cell centre to geometry, metres."""
    room_ids: np.ndarray
    """int16 (H, W): id of the room containing the cell centre, -1 for none."""

    def memo(self, key: Hashable, compute: Callable[[], T]) -> T:
        """``compute()``, computed the first time ``key`` is asked for, then remembered on this grid.

        For values that depend on the grid alone (a grid never changes). Pick keys that name the
        computation and its parameters.
        """
        store = self.__dict__.setdefault("_memo", {})  # the dataclass is frozen; its __dict__ is not
        if key not in store:
            store[key] = compute()
        return store[key]

    @cached_property
    def surely_free(self) -> np.ndarray:
        """bool (H, W): every point of the cell (not just its centre) is farther than ``radius`` from geometry.

        A body centred anywhere in such a cell cannot collide; ``navigable`` only promises that for centres.
        """
        return self.clearance >= self.radius + self.cell * math.sqrt(2) / 2

    def is_surely_free(self, x: float, y: float) -> bool:
        """Whether an agent centred at (x, y) is certainly clear of all geometry."""
        row, col = self.to_cell(x, y)
        return self.in_bounds(row, col) and bool(self.surely_free[row, col])

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return self.navigable.shape  # type: ignore[return-value]

    def to_cell(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of the cell containing world point (x, y); may lie outside the grid."""
        return int(math.floor((y - self.y0) / self.cell)), int(math.floor((x - self.x0) / self.cell))

    def to_world(self, row: int | np.ndarray, col: int | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) of cell centres."""
        return self.x0 + (np.asarray(col) + 0.5) * self.cell, self.y0 + (np.asarray(row) + 0.5) * self.cell

    def in_bounds(self, row: int, col: int) -> bool:
        """Whether (row, col) is a cell of the grid."""
        return 0 <= row < self.navigable.shape[0] and 0 <= col < self.navigable.shape[1]

    def is_navigable(self, x: float, y: float) -> bool:
        """Whether the agent may stand centred at world point (x, y)."""
        row, col = self.to_cell(x, y)
        return self.in_bounds(row, col) and bool(self.navigable[row, col])

    def room_at(self, x: float, y: float) -> int:
        """Id of the room containing (x, y), -1 outside rooms."""
        row, col = self.to_cell(x, y)
        return int(self.room_ids[row, col]) if self.in_bounds(row, col) else -1


def _box_cells(grid_x0: float, grid_y0: float, cell: float, shape: tuple[int, int], box) -> tuple[slice, slice]:
    """Row/col slices of every cell the box's footprint overlaps (conservative)."""
    c0 = max(0, int(math.floor((box.x0 - grid_x0) / cell)))
    c1 = min(shape[1], int(math.ceil((box.x1 - grid_x0) / cell)))
    r0 = max(0, int(math.floor((box.y0 - grid_y0) / cell)))
    r1 = min(shape[0], int(math.ceil((box.y1 - grid_y0) / cell)))
    return slice(r0, r1), slice(c0, c1)


def to_pixels(points: np.ndarray, x0: float, y0: float, cell: float) -> np.ndarray:
    """World (x, y) to fractional pixel coordinates (col, row) for cv2, with 4 bits of subpixel."""
    px = (points - np.array([x0, y0])) / cell - 0.5
    return np.round(px * 16).astype(np.int32)


def occupancy_slice(scene: SceneGeometry, cell: float, z_low: float, z_high: float, margin: float = 0.5):
    """Occupancy of the horizontal slab ``z_low..z_high``: (occupied, inside_rooms, x0, y0).

    ``occupied`` marks every cell whose footprint overlaps geometry in the slab; boxes
    are rasterised exactly, meshes by the footprint of the triangles in the slab
    plus their filled cross-sections. ``inside_rooms`` marks
    cells whose centre lies in some room polygon (all True when the scene has no rooms).
    """
    xmin, ymin, xmax, ymax = scene.bounds()
    x0, y0 = xmin - margin, ymin - margin
    shape = (int(math.ceil((ymax + margin - y0) / cell)), int(math.ceil((xmax + margin - x0) / cell)))
    occupied = np.zeros(shape, dtype=bool)
    for box in (*scene.walls, *scene.obstacles):
        if box.z1 > z_low and box.z0 < z_high:
            occupied[_box_cells(x0, y0, cell, shape, box)] = True
    if scene.meshes:
        canvas = np.zeros(shape, dtype=np.uint8)
        for mesh in scene.meshes:
            _rasterise_mesh(canvas, mesh, z_low, z_high, x0, y0, cell)
        occupied |= canvas.astype(bool)
    if scene.rooms:
        inside = np.zeros(shape, dtype=np.uint8)
        for room in scene.rooms:
            cv2.fillPoly(inside, [to_pixels(np.asarray(room.polygon), x0, y0, cell)], 1, shift=4)
        inside_rooms = inside.astype(bool)
    else:
        inside_rooms = np.ones(shape, dtype=bool)
    return occupied, inside_rooms, x0, y0


@dataclass(frozen=True)
class _Footprint:
    """An axis-aligned rectangle, for ``_box_cells``."""

    x0: float
    y0: float
    x1: float
    y1: float


MESH_SUPERSAMPLE = 8
"""Meshes are painted on a grid this many times finer, then a cell is occupied where any of its fine pixels is."""


ROOM_SHELL_AREA = 4.0
"""A closed body of negative volume is a room seen from inside when its footprint is at least this (m^2) and it is
taller than the agent; a smaller one is an object whose faces were wound inward (it stays a solid)."""


def _room_shell(body, z_high: float) -> bool:
    """Whether a watertight body is a room's shell seen from inside: negative volume (faces wound inward), a
    footprint of ``ROOM_SHELL_AREA`` or more, and a top above the agent's height."""
    (x0, y0, _), (x1, y1, top) = body.bounds
    return body.volume < 0 and (x1 - x0) * (y1 - y0) >= ROOM_SHELL_AREA and top >= z_high


def _rasterise_mesh(canvas: np.ndarray, mesh, z_low: float, z_high: float, x0: float, y0: float, cell: float) -> None:
    """Paint the cells a mesh occupies in the slab ``z_low..z_high``: what its surfaces and its solids cover.

    A *solid* (a watertight connected component: a wall or a piece of furniture modelled as a closed body, whatever
    way its faces are wound) occupies its cross-sections, filled, at a few heights of the slab (one body at a time:
    touching bodies traced as one outline are no simple polygon). A *surface* (the rest: a scan's walls, a table
    top, and a closed shell of negative volume, whose faces point inward, as large as a room and taller than the
    agent: a room modelled with its walls, floor and ceiling, seen from inside, ``_room_shell``) occupies where
    its triangles that cross the slab project, outlines included (a vertical face projects to a line), each
    triangle painted on its own (their union).

    A cross-section that is an axis-aligned rectangle (a box's) occupies exactly the cells a box does; other
    shapes are painted on a grid ``MESH_SUPERSAMPLE`` times finer (OpenCV fills every fine pixel a polygon
    overlaps, and a line's pixels), and a cell is occupied when any of its fine pixels is.
    """
    import trimesh  # heavy, and only scenes with meshes need it

    k = MESH_SUPERSAMPLE
    fine = np.zeros((canvas.shape[0] * k, canvas.shape[1] * k), dtype=np.uint8)
    fine_cell = cell / k
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    groups = trimesh.graph.connected_components(tm.face_adjacency, nodes=np.arange(len(tm.faces)), min_len=1)
    surface_faces = []
    for faces in groups:
        body = tm.submesh([faces], append=True, repair=False)
        lo, hi = body.bounds[:, 2]
        if hi <= z_low or lo >= z_high:
            continue
        if not body.is_watertight or _room_shell(body, z_high):  # open, or a closed shell seen from inside
            surface_faces.append(faces)
            continue
        for height in np.linspace(max(z_low, lo), min(z_high, hi), 5)[1:-1]:
            section = body.section(plane_origin=(0.0, 0.0, float(height)), plane_normal=(0.0, 0.0, 1.0))
            if section is None:
                continue
            loops = []
            for d in section.discrete:
                xy = np.asarray(d)[:, :2]
                (lo_x, lo_y), (hi_x, hi_y) = xy.min(axis=0), xy.max(axis=0)
                area = abs(np.dot(xy[:, 0], np.roll(xy[:, 1], -1)) - np.dot(xy[:, 1], np.roll(xy[:, 0], -1))) / 2
                if abs(area - (hi_x - lo_x) * (hi_y - lo_y)) <= 1e-9 * max(area, 1.0):  # fills its bounding box
                    rows, cols = _box_cells(x0, y0, cell, canvas.shape, _Footprint(lo_x, lo_y, hi_x, hi_y))
                    canvas[rows, cols] = 1
                else:
                    loops.append(to_pixels(xy, x0, y0, fine_cell))
            cv2.fillPoly(fine, loops, 1, lineType=cv2.LINE_8, shift=4)
    if surface_faces:
        tri = mesh.vertices[mesh.faces[np.concatenate(surface_faces)]]
        z = tri[:, :, 2]
        hit = (z.max(axis=1) > z_low) & (z.min(axis=1) < z_high)
        polys = [to_pixels(t[:, :2], x0, y0, fine_cell) for t in tri[hit]]
        paint_triangles(fine, polys)
        if polys:
            cv2.polylines(fine, polys, True, 1, lineType=cv2.LINE_8, shift=4)
    canvas |= fine.reshape(canvas.shape[0], k, canvas.shape[1], k).any(axis=(1, 3)).astype(np.uint8)


def paint_triangles(canvas: np.ndarray, triangles: list[np.ndarray]) -> None:
    """Paint the union of ``triangles`` (pixel coordinates with 4 bits of subpixel, ``to_pixels``) on ``canvas``,
    one at a time: one ``cv2.fillPoly`` over them all fills by parity, so where triangles overlap or are duplicated
    they cancel (a floor of many triangles came out as a checkerboard with holes)."""
    for triangle in triangles:
        cv2.fillConvexPoly(canvas, triangle, 1, lineType=cv2.LINE_8, shift=4)


def room_id_raster(scene: SceneGeometry, shape: tuple[int, int], x0: float, y0: float, cell: float) -> np.ndarray:
    """int16 raster of room ids (-1 outside every room)."""
    ids = np.full(shape, -1, dtype=np.int16)
    for room in scene.rooms:
        mask = np.zeros(shape, dtype=np.uint8)
        cv2.fillPoly(mask, [to_pixels(np.asarray(room.polygon), x0, y0, cell)], 1, shift=4)
        ids[mask.astype(bool)] = room.id
    return ids


def navigability_grid(
    scene: SceneGeometry,
    radius: float = _TASK.agent_radius,
    cell: float = _TASK.grid_cell,
    height: float = _TASK.agent_height,
) -> NavGrid:
    """The scene's navigability grid: free space at agent height eroded by the agent radius.

    Conservative by construction, so a grid-navigable cell centre is collision-free
    in the PyBullet world: occupied cells cover every cell the geometry touches, and
    a cell is navigable only when its centre is ``radius`` plus half a cell diagonal
    away from every occupied cell centre.
    """
    if cell <= 0 or radius < 0:
        raise ValueError(f"need cell > 0 and radius >= 0, got cell={cell}, radius={radius}")
    occupied, inside, x0, y0 = occupancy_slice(scene, cell, FLOOR_CLEARANCE, height)
    blocked = occupied | ~inside
    clearance = ndimage.distance_transform_edt(~blocked) * cell - cell * math.sqrt(2) / 2
    navigable = clearance >= radius
    room_ids = room_id_raster(scene, blocked.shape, x0, y0, cell)
    return NavGrid(
        x0=x0,
        y0=y0,
        cell=cell,
        radius=radius,
        occupied=blocked,
        navigable=navigable,
        clearance=clearance.astype(np.float32),
        room_ids=room_ids,
    )
