"""Stage 2b: keep every room the route crosses, whole; drop the rest of the layout; crop.

Rooms come from the scene. A scene without rooms (a raw scan) has its free
layout segmented into rooms by a distance-transform watershed first.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from skena_bench.scenes.grid import room_id_raster
from skena_bench.scenes.rooms import room_labels
from skena_bench.scenes.types import Room, Scene
from skena_bench.sketch.occupancy import OccupancyMap


@dataclass(frozen=True, eq=False)
class RouteRegion:
    """The part of the layout a sketch shows."""

    room_ids: tuple[int, ...]
    """Rooms the route crosses, in the order it enters them."""
    rooms: tuple[Room, ...]
    """Those rooms (polygons in world metres)."""
    free: np.ndarray
    """bool (H, W) on the layout grid: free floor of the kept rooms (doorways between them included)."""
    bounds: tuple[float, float, float, float]
    """World (xmin, ymin, xmax, ymax) of the crop, margin included."""


def segment_rooms(layout: OccupancyMap, min_room_area: float = 2.0, door_width: float = 1.0) -> tuple[Room, ...]:
    """Rooms of a layout that has none, by watershed on the distance transform of free space (``room_labels``)."""
    labels = room_labels(layout.free, layout.cell, door_width)
    rooms = []
    for k in range(1, int(labels.max()) + 1):
        mask = ((labels == k) & layout.free).astype(np.uint8)
        if mask.sum() * layout.cell**2 < min_room_area:
            continue
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        contour = max(contours, key=cv2.contourArea)
        poly = cv2.approxPolyDP(contour, epsilon=max(1.0, 0.1 / layout.cell), closed=True)[:, 0, :]
        xs, ys = layout.to_world(poly[:, 1], poly[:, 0])
        rooms.append(Room(id=len(rooms), type="room", polygon=tuple(zip(xs.tolist(), ys.tolist()))))
    return tuple(rooms)


def scene_rooms(scene: Scene, layout: OccupancyMap) -> tuple[Room, ...]:
    """The scene's rooms, or rooms segmented from the layout when it has none."""
    return scene.rooms if scene.rooms else segment_rooms(layout)


def route_region(scene: Scene, layout: OccupancyMap, route: np.ndarray, margin: float = 0.5) -> RouteRegion:
    """The rooms the route crosses, their free floor and the crop around them."""
    rooms = scene_rooms(scene, layout)
    labelled = Scene(name="rooms", rooms=rooms, walls=scene.walls, obstacles=scene.obstacles, meshes=scene.meshes)
    raster = room_id_raster(labelled, layout.free.shape, layout.x0, layout.y0, layout.cell)
    crossed: list[int] = []
    for x, y in route:
        r, c = layout.to_cell(float(x), float(y))
        rid = int(raster[r, c]) if 0 <= r < raster.shape[0] and 0 <= c < raster.shape[1] else -1
        if rid >= 0 and rid not in crossed:
            crossed.append(rid)
    if not crossed:
        raise ValueError("the route crosses no room of the scene")
    keep = np.isin(raster, crossed)
    kept_rooms = tuple(r for r in rooms if r.id in crossed)
    # Free floor of the kept rooms; a cell of dilation takes in the doorway cells on their walls.
    free = layout.free & ndimage.binary_dilation(keep, iterations=2)
    pts = np.concatenate([np.asarray(r.polygon) for r in kept_rooms] + [route])
    (xmin, ymin), (xmax, ymax) = pts.min(axis=0), pts.max(axis=0)
    return RouteRegion(
        room_ids=tuple(crossed),
        rooms=kept_rooms,
        free=free,
        bounds=(float(xmin - margin), float(ymin - margin), float(xmax + margin), float(ymax + margin)),
    )
