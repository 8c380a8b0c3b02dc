"""Real scenes: triangle-mesh files (``.glb``/``.gltf``/``.obj``/``.ply``) into skena-bench scenes, one per storey.

    skena-bench scenes import house.glb --out scenes/          # Matterport3D / HM3D .glb: y up, metres
    skena-bench scenes import flat.obj --up z --scale 0.01 --out scenes/   # an .obj in centimetres, z up

What happens to a file, in order (``import_mesh``):

1. **Read** with trimesh (every node of a glTF scene graph placed by its transform); face colours from the file's
   colours or textures where trimesh gives them, quantised into at most ``MAX_COLOR_GROUPS`` meshes.
2. **Up axis** to z: given (``up``), or glTF's convention (y) for ``.glb``/``.gltf``, or for other formats the
   axis along which the model is thinnest (an indoor model is wider than it is tall), said in the notes.
3. **Units**: multiplied by ``scale``; a model more than ``MAX_EXTENT`` metres across is refused as not in metres.
4. **Floors** from the histogram of upward-facing triangle area over height (``FLOOR_BIN`` bins): every level
   holding at least ``min_floor_area`` m^2 and a quarter of the largest level is a floor, levels nearer than
   ``MIN_STOREY`` to a lower floor merged into it. One scene per floor (``floor`` picks one): the triangles from
   just below it to just below the next floor, moved so that the floor lies at z = 0.
5. **Rooms** from a Matterport3D ``.house`` file beside the mesh (or given) for its regions on that level, else
   from the distance-transform watershed of the free floor (``skena_bench.sketch.region.segment_rooms``).
6. **Checks**: a storey whose free space cannot hold an episode (its largest free area is less than
   ``MIN_EPISODE_SPAN`` across) is refused with the numbers.

Scenes are written as ``<name>.json.gz`` with an ``index.json`` of names, content hashes and sources.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy import ndimage

from skena_bench.config import TaskConfig
from skena_bench.core import sha256_file
from skena_bench.errors import InvalidArgument
from skena_bench.scenes.grid import paint_triangles, to_pixels
from skena_bench.scenes.import_config import ImportOptions, MeshImportError
from skena_bench.scenes.import_report import StoreyReport
from skena_bench.scenes.types import Mesh, Room, Scene, signed_area

FORMATS = (".glb", ".gltf", ".obj", ".ply")
"""Mesh files the importer reads."""
FLOOR_BIN = 0.05
"""Height bins of the floor histogram, metres."""
MIN_STOREY = 1.8
"""Floors nearer than this above a lower floor are part of the lower storey (steps, a sunken room)."""
MIN_WALL_AREA, MIN_WALL_RATIO = 1.0, 0.25
"""A level above the lowest floor is a storey only with this much wall standing on it (``wall_area_above``): at
least ``MIN_WALL_AREA`` m^2 and ``MIN_WALL_RATIO`` times its own area. Measured: procedural apartments stacked 6-8
times their area, the ground floor of PyBullet's samurai monastery 1.7 times, its attic level at 8.99 m 0.18 times;
a 1,000 m^2 open hall walled round both faces would have about 0.3."""
WALL_BAND = (0.3, 1.5)
"""Heights above a level (metres) where ``wall_area_above`` looks for walls."""
MAX_EXTENT = 300.0
"""A model wider than this (metres, after --scale) is taken for one in other units."""
MIN_EPISODE_SPAN = 5.0
"""An episode needs a geodesic distance of 5 m (SPEC): a storey whose largest free area spans less holds none."""
MAX_COLOR_GROUPS = 24
"""Face colours are quantised into at most this many meshes (a ``Mesh`` has one colour)."""
UPWARD = 0.9
"""A triangle faces up when the z component of its unit normal exceeds this."""
_TASK = TaskConfig()

MATTERPORT_REGION_TYPES = {
    "a": "bathroom", "b": "bedroom", "c": "closet", "d": "dining room", "e": "entryway", "f": "family room",
    "g": "garage", "h": "hallway", "i": "library", "j": "laundry room", "k": "kitchen", "l": "living room",
    "m": "meeting room", "n": "lounge", "o": "office", "p": "porch", "r": "rec room", "s": "stairs",
    "t": "toilet", "u": "utility room", "v": "tv room", "w": "workout room", "x": "outdoor", "y": "balcony",
    "z": "other room", "B": "bar", "C": "classroom", "D": "dining booth", "S": "spa", "Z": "junk",
}  # fmt: skip
"""Matterport3D's region label codes (its data organisation notes) -> our room types."""


@dataclass
class Triangles:
    """A model as one triangle soup: (N, 3) vertices, (M, 3) faces, (M, 3) face colours in [0, 1]."""

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    notes: list[str] = field(default_factory=list)


def read_triangles(path: Path) -> Triangles:
    """Every triangle of a mesh file, placed by its scene graph; MeshImportError if trimesh cannot read it."""
    import trimesh

    if path.suffix.lower() not in FORMATS:
        raise MeshImportError(f"{path}: not a mesh file skena-bench reads ({', '.join(FORMATS)})")
    try:
        loaded = trimesh.load(path, force="scene", process=False)
        mesh = loaded.to_geometry() if hasattr(loaded, "to_geometry") else loaded.dump(concatenate=True)
    except Exception as exc:  # trimesh raises many types for a broken file
        raise MeshImportError(f"{path} cannot be read as a mesh ({type(exc).__name__}: {exc})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise MeshImportError(f"{path} holds no triangles (a point cloud or an empty file?)")
    vertices = np.asarray(mesh.vertices, np.float64)
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        first = int(np.argmax(bad))
        raise MeshImportError(
            f"{path}: {int(bad.sum())} of {len(vertices)} vertices have NaN or infinite coordinates (the first: "
            f"vertex {first}, {tuple(float(v) for v in vertices[first])}), so the model has no size or floor to "
            "measure; repair or re-export the mesh (e.g. in Blender) and import it again"
        )
    try:
        visual = mesh.visual if mesh.visual.kind != "texture" else mesh.visual.to_color()
        colors = np.asarray(visual.face_colors, dtype=np.float64)[:, :3] / 255.0
    except Exception:  # no colours, or a texture trimesh cannot sample: grey
        colors = np.full((len(mesh.faces), 3), 0.7)
    return Triangles(vertices, np.asarray(mesh.faces, np.int64), colors)


def to_z_up(tri: Triangles, up: str, suffix: str) -> str:
    """Rotate ``tri`` in place so that its up axis is z; the axis used (``auto`` resolved)."""
    if up == "auto":
        if suffix in (".glb", ".gltf"):
            up = "y"
            tri.notes.append("up axis y (glTF's convention; pass --up z for a file that breaks it)")
        else:
            extent = np.ptp(tri.vertices, axis=0)
            up = "yz"[int(np.argmin(extent[1:]))] if np.argmin(extent) != 0 else "z"
            tri.notes.append(f"up axis {up} (the thinnest of y and z: {extent[1]:.1f} and {extent[2]:.1f} units; "
                             "pass --up to override)")  # fmt: skip
    if up == "y":  # (x, y, z) with y up -> (x, -z, y): right-handed, z up
        v = tri.vertices
        tri.vertices = np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1)
    return up


def face_normals_and_areas(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    return cross / np.maximum(norm, 1e-12)[:, None], norm / 2


def find_floors(tri: Triangles, min_area: float) -> list[float]:
    """Heights of the floors: levels of upward-facing area, the lowest of each storey (see the module notes)."""
    normals, areas = face_normals_and_areas(tri.vertices, tri.faces)
    corners_z = tri.vertices[tri.faces][:, :, 2]
    up = normals[:, 2] > UPWARD
    if not up.any():
        return []
    z = corners_z[up].mean(axis=1)
    lo = z.min()
    bins = np.floor((z - lo) / FLOOR_BIN).astype(int)
    level_area = np.bincount(bins, weights=areas[up])
    floors: list[float] = []
    threshold = max(min_area, 0.25 * level_area.max())
    for k in np.nonzero(level_area >= threshold)[0]:
        height = float(np.average(z[bins == k], weights=areas[up][bins == k]))
        if not floors:  # the lowest level is a storey whatever stands on it
            floors.append(height)
            continue
        if height - floors[-1] < MIN_STOREY:
            continue
        if horizontal_area_above(normals, areas, corners_z, height) >= 0.5 * level_area[k]:
            tri.notes.append(f"the level at {height:.2f} m lies under a slab less than the agent's height above it "
                             "(a ceiling's top under the next floor): not a storey")  # fmt: skip
            continue
        walls = wall_area_above(normals, areas, corners_z, height)
        need = max(MIN_WALL_AREA, MIN_WALL_RATIO * level_area[k])
        if walls < need:
            tri.notes.append(f"the level at {height:.2f} m is a roof, a ceiling's top or an attic, not a storey: "
                             f"{walls:.1f} m^2 of walls stand on its {level_area[k]:.1f} m^2 between "
                             f"{WALL_BAND[0]} and {WALL_BAND[1]} m above it, and a storey has at least "
                             f"{need:.1f}")  # fmt: skip
            continue
        floors.append(height)
    return floors


def horizontal_area_above(normals: np.ndarray, areas: np.ndarray, corners_z: np.ndarray, height: float) -> float:
    """Area (m^2) of the horizontal triangles above ``height`` by more than a floor bin and less than the agent's
    height: a slab that leaves no room to stand on the level. The triangles as ``face_normals_and_areas`` gives
    them, with their corners' heights ``corners_z`` (M, 3)."""
    z = corners_z.mean(axis=1)
    flat = (np.abs(normals[:, 2]) > UPWARD) & (z > height + 2 * FLOOR_BIN) & (z < height + _TASK.agent_height)
    return float(areas[flat].sum())


def wall_area_above(normals: np.ndarray, areas: np.ndarray, corners_z: np.ndarray, height: float) -> float:
    """Area (m^2) of the near-vertical triangles that reach into the band ``WALL_BAND`` above ``height``: the walls
    and furniture standing on a level, which a roof or a ceiling slab's top has none of. The triangles as in
    ``horizontal_area_above``."""
    standing = (np.abs(normals[:, 2]) < 0.3) & (corners_z.max(axis=1) > height + WALL_BAND[0])
    standing &= corners_z.min(axis=1) < height + WALL_BAND[1]
    return float(areas[standing].sum())


def storey(tri: Triangles, floors: list[float], k: int) -> Triangles:
    """The triangles of storey ``k`` (from just below its floor to just below the next), its floor at z = 0."""
    lo = floors[k] - 0.1
    hi = floors[k + 1] - 0.1 if k + 1 < len(floors) else np.inf
    z = tri.vertices[tri.faces][:, :, 2]
    keep = (z.max(axis=1) > lo) & (z.min(axis=1) < hi)
    faces = tri.faces[keep]
    used, inverse = np.unique(faces, return_inverse=True)
    vertices = tri.vertices[used] - np.array([0.0, 0.0, floors[k]])
    return Triangles(vertices, inverse.reshape(-1, 3), tri.colors[keep], list(tri.notes))


def color_meshes(tri: Triangles) -> tuple[Mesh, ...]:
    """The triangles as meshes of one colour each: face colours quantised, at most ``MAX_COLOR_GROUPS`` groups."""
    levels = 4
    codes = np.clip((tri.colors * levels).astype(int), 0, levels - 1) @ np.array([levels * levels, levels, 1])
    kinds, inverse, counts = np.unique(codes, return_inverse=True, return_counts=True)
    order = np.argsort(-counts)
    group_of_kind = np.empty(len(kinds), int)
    group_of_kind[order] = np.minimum(np.arange(len(kinds)), MAX_COLOR_GROUPS - 1)
    groups = group_of_kind[inverse]
    meshes = []
    for g in range(groups.max() + 1):
        faces = tri.faces[groups == g]
        if not len(faces):
            continue
        used, inverse_v = np.unique(faces, return_inverse=True)
        color = tuple(float(c) for c in tri.colors[groups == g].mean(axis=0))
        meshes.append(Mesh(tri.vertices[used], inverse_v.reshape(-1, 3), color=color, label="mesh"))
    return tuple(meshes)


def floor_mask(tri: Triangles, shape: tuple[int, int], x0: float, y0: float, cell: float) -> np.ndarray:
    """bool (H, W): cells under an upward-facing triangle at floor height (z = 0), small seams closed: the union of
    the floor's triangles, however the floor is cut (one polygon, a fan, strips with shared edges, duplicates)."""
    normals, _ = face_normals_and_areas(tri.vertices, tri.faces)
    pts = tri.vertices[tri.faces]
    at_floor = (normals[:, 2] > UPWARD) & (np.abs(pts[:, :, 2]).max(axis=1) < 2 * FLOOR_BIN)
    canvas = np.zeros(shape, np.uint8)
    paint_triangles(canvas, [to_pixels(t[:, :2], x0, y0, cell) for t in pts[at_floor]])  # their union
    return ndimage.binary_closing(canvas.astype(bool), structure=np.ones((3, 3)), iterations=2) | canvas.astype(bool)


def read_house_regions(path: Path, level: int) -> tuple[Room, ...]:
    """The rooms of one level of a Matterport3D ``.house`` file: each region's floor polygon (its surfaces'
    vertices, x and y in the mesh's z-up frame, metres), typed by its label code."""
    regions: dict[int, tuple[int, str]] = {}
    surfaces: dict[int, int] = {}
    vertices: dict[int, list[tuple[float, float]]] = {}
    try:
        for line in path.read_text().splitlines():
            t = line.split()
            if not t:
                continue
            if t[0] == "R":
                regions[int(t[1])] = (int(t[2]), t[5])
            elif t[0] == "S":
                surfaces[int(t[1])] = int(t[2])
            elif t[0] == "V":
                vertices.setdefault(int(t[2]), []).append((float(t[4]), float(t[5])))
    except (ValueError, IndexError, OSError) as exc:
        raise MeshImportError(f"{path} is not a Matterport3D .house file ({exc})") from None
    rooms = []
    for surface, region in sorted(surfaces.items()):
        if region not in regions or regions[region][0] != level or len(vertices.get(surface, [])) < 3:
            continue
        label = regions[region][1]
        polygon = vertices[surface]
        if signed_area(polygon) < 0:
            polygon = polygon[::-1]
        rooms.append(Room(id=len(rooms), type=MATTERPORT_REGION_TYPES.get(label, "room"), polygon=tuple(polygon)))
    return tuple(rooms)


def free_space_span(free: np.ndarray, cell: float) -> float:
    """The diagonal (metres) of the bounding box of the largest 4-connected free area."""
    labels, count = ndimage.label(free)
    if count == 0:
        return 0.0
    largest = np.argmax(np.bincount(labels.ravel())[1:]) + 1
    rows, cols = np.nonzero(labels == largest)
    return float(math.hypot(np.ptp(rows) + 1, np.ptp(cols) + 1) * cell)


def build_storey_scene(
    tri: Triangles, name: str, rooms: tuple[Room, ...] | None, source: dict[str, Any],
    report: StoreyReport | None = None,
) -> Scene:  # fmt: skip
    """A scene of one storey's triangles: colour meshes, rooms (watershed when ``rooms`` is None), ceiling.
    ``report`` (when given) is filled with what was found, the refusal's cause included (MeshImportError)."""
    from skena_bench.scenes.grid import FLOOR_CLEARANCE, occupancy_slice

    report = report if report is not None else StoreyReport(name, 0.0, (0.0, 0.0, 0.0))
    meshes = color_meshes(tri)
    top = float(tri.vertices[:, 2].max())
    ceiling = min(max(top, 2.0), 6.0)
    bare = Scene(name=name, meshes=meshes, ceiling_height=ceiling, source=source)
    cell = _TASK.grid_cell
    occupied, _, x0, y0 = occupancy_slice(bare, cell, FLOOR_CLEARANCE, _TASK.agent_height)
    floor = floor_mask(tri, occupied.shape, x0, y0, cell)
    free = floor & ~occupied
    clearance = ndimage.distance_transform_edt(free) * cell - cell * math.sqrt(2) / 2  # as navigability_grid's
    shrunk = clearance >= _TASK.agent_radius
    report.floor_area, report.free_area = float(floor.sum() * cell**2), float(free.sum() * cell**2)
    report.shrunk_area = float(shrunk.sum() * cell**2)
    report.ignored += ignored_above(tri, _TASK.agent_height)
    lattice = (x0, y0, cell)
    span = free_space_span(shrunk, cell)
    if span < MIN_EPISODE_SPAN:
        report.measure_regions(shrunk, occupied, None, lattice)
        report.layers = (floor, occupied, shrunk, lattice)
        report.refusal = refusal_cause(report, span)
        raise MeshImportError(f"{name}: no episode fits this storey: {report.refusal}")
    if rooms is None:
        rooms = watershed_rooms(free, (x0, y0, cell), floor, bounds=bare.bounds())
    scene = Scene(name=name, meshes=meshes, rooms=rooms, ceiling_height=ceiling, source=source)
    grid = scene.navigability()
    report.navigable_area, report.rooms = float(grid.navigable.sum() * cell**2), len(rooms)
    if grid.shape == occupied.shape and (grid.x0, grid.y0) == (x0, y0):
        report.measure_regions(grid.navigable, occupied, grid.room_ids, lattice)
        report.layers = (floor, occupied, grid.navigable, lattice)
    return scene


def ignored_above(tri: Triangles, height: float) -> list[str]:
    """What of a storey lies wholly above the agent's ``height`` and so never blocks it, in words."""
    z = tri.vertices[tri.faces][:, :, 2]
    above = z.min(axis=1) >= height
    if not above.any():
        return []
    normals, areas = face_normals_and_areas(tri.vertices, tri.faces)
    ceiling = float(areas[above & (normals[:, 2] < -UPWARD)].sum())
    what = f", {ceiling:.1f} m^2 of it facing down (a ceiling)" if ceiling >= 1.0 else ""
    return [f"{int(above.sum()):,} triangles wholly above the agent's height ({height} m){what}: they never block"]


def refusal_cause(report: StoreyReport, span: float) -> str:
    """Why a storey holds no episode, from its numbers: the first of a model too small for metres, no floor, a floor
    under geometry, a free floor in pieces."""
    x, y, _ = report.extent
    need = f"an episode needs a free area {MIN_EPISODE_SPAN:.0f} m across for an agent of radius {_TASK.agent_radius} m"
    if max(x, y) < MIN_EPISODE_SPAN * 1.5:
        return (f"the model is only {x:.2f} x {y:.2f} m across, and {need}: if it is not in metres, pass --scale "
                "(0.01 for centimetres, 0.001 for millimetres)")  # fmt: skip
    if report.floor_area < 1.0:
        return (f"almost no floor at this height ({report.floor_area:.1f} m^2 of upward-facing triangles under a "
                f"{x:.1f} x {y:.1f} m model): is the up axis right (--up y or --up z)?")  # fmt: skip
    if report.free_area < 0.2 * report.floor_area:
        return (f"{1 - report.free_area / report.floor_area:.0%} of the {report.floor_area:.1f} m^2 floor lies under "
                "geometry between the step height and the agent's height, so the rooms are taken for solid: a slab "
                "or a closed body at that height? (" + need + ")")  # fmt: skip
    pieces = ", ".join(f"{r.area:.1f}" for r in report.regions[:5]) or "none"
    return (f"the free floor ({report.free_area:.1f} m^2) is in pieces too small: the largest region spans "
            f"{span:.1f} m and {need} (regions, m^2: {pieces}); the figure shows where")  # fmt: skip


def watershed_rooms(
    free: np.ndarray,
    lattice: tuple[float, float, float],
    floor: np.ndarray,
    min_room_area: float = 2.0,
    bounds: tuple[float, float, float, float] | None = None,
) -> tuple[Room, ...]:
    """Rooms that tile the floor: the watershed basins of the free floor (``room_labels``), basins under
    ``min_room_area`` m^2 given to their neighbours, and every floor cell (under furniture, along walls) given to
    the nearest basin. The navigability grid keeps only what lies inside some room, so the rooms must cover all
    the free floor, not only the outline a traced basin would have. ``lattice`` is (x0, y0, cell) of the grids:
    the world corner of cell (0, 0) and the cell size."""
    from skena_bench.scenes.rooms import room_labels

    x0, y0, cell = lattice
    labels = room_labels(free, cell)
    sizes = np.bincount(labels.ravel())
    labels[np.isin(labels, np.nonzero(sizes * cell * cell < min_room_area)[0])] = 0
    if not labels.any():
        labels = free.astype(np.int32)
    nearest = ndimage.distance_transform_edt(labels == 0, return_distances=False, return_indices=True)
    spread = np.where(floor, labels[nearest[0], nearest[1]], 0)
    rooms = []
    for k in np.unique(spread[spread > 0]):
        mask = ndimage.binary_dilation(spread == k, iterations=1).astype(np.uint8)  # over the shared borders
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        contour = max(contours, key=cv2.contourArea)
        poly = cv2.approxPolyDP(contour, epsilon=0.5, closed=True)[:, 0, :]
        if len(poly) < 3:
            continue
        xs, ys = x0 + (poly[:, 0] + 0.5) * cell, y0 + (poly[:, 1] + 0.5) * cell  # cell centres (x: column)
        if bounds is not None:  # rooms within the geometry's bounds, so the grid's lattice stays the geometry's
            xs, ys = np.clip(xs, bounds[0], bounds[2]), np.clip(ys, bounds[1], bounds[3])
        rooms.append(Room(id=len(rooms), type="room", polygon=tuple(zip(xs.tolist(), ys.tolist()))))
    return tuple(rooms)


def import_mesh(
    path: str | Path, options: ImportOptions | None = None, reports: list[StoreyReport] | None = None
) -> tuple[list[Scene], list[str]]:
    """The scenes of a mesh file (one per storey, or the one ``options.floor`` names) and notes on what was assumed.
    ``reports``, when given, gets a ``StoreyReport`` per storey tried, refused ones included."""
    options = options or ImportOptions()
    options.check()
    path = Path(path)
    if not path.is_file():
        raise MeshImportError(f"no such file {path}")
    tri = read_triangles(path)
    up = to_z_up(tri, options.up, path.suffix.lower())
    tri.vertices = tri.vertices * options.scale
    extent = np.ptp(tri.vertices, axis=0)
    if extent[:2].max() > MAX_EXTENT:
        raise MeshImportError(
            f"{path} spans {extent[0]:.0f} x {extent[1]:.0f} x {extent[2]:.0f} units: as metres that is no indoor "
            f"scene. If it is in centimetres pass --scale 0.01, in millimetres --scale 0.001"
        )
    floors = find_floors(tri, options.min_floor_area)
    if not floors:
        raise MeshImportError(
            f"{path}: no floor found (no upward-facing surface of {options.min_floor_area} m^2 or more at one height, "
            f"with z up after --up {up}). Is the up axis right (--up y or --up z), and is the model in metres?"
        )
    chosen = range(len(floors)) if options.floor is None else [options.floor]
    if options.floor is not None and options.floor >= len(floors):
        raise MeshImportError(f"--floor {options.floor}: {path} has {len(floors)} floor(s), at heights "
                              f"{', '.join(f'{f:.2f}' for f in floors)} m")  # fmt: skip
    house = Path(options.house) if options.house else path.with_suffix(".house")
    notes = list(tri.notes) + [f"{len(floors)} floor(s) at {', '.join(f'{f:.2f}' for f in floors)} m"]
    digest = sha256_file(path)
    scenes: list[Scene] = []
    problems: list[MeshImportError] = []
    for k in chosen:
        part = storey(tri, floors, k)
        name = options.name or path.stem
        if len(floors) > 1 and (options.name is None or options.floor is None):
            name = f"{name}-floor{k}"
        rooms = (read_house_regions(house, k) or None) if house.is_file() else None
        source = {"importer": "skena-bench", "file": path.name, "sha256": digest, "up": up, "scale": options.scale,
                  "floor": k, "floor_height": round(floors[k], 6),
                  "rooms": "house file" if rooms else "watershed"}  # fmt: skip
        report = StoreyReport(name, floors[k], tuple(float(v) for v in np.ptp(part.vertices, axis=0)))
        report.file_notes = notes
        if reports is not None:
            reports.append(report)
        try:
            scenes.append(build_storey_scene(part, name, rooms, source, report))
        except MeshImportError as exc:
            if options.floor is not None:
                raise
            problems.append(exc)
            notes.append(f"floor {k} skipped: {exc}")
    if not scenes:
        raise problems[0]
    return scenes, notes


def _log_report(report: StoreyReport, out: Path, log) -> None:
    """Draw the report's figure into ``out`` (``<name>.import.png``) and log its lines."""
    if report.layers is not None:
        report.figure(out / f"{report.name}.import.png", *report.layers)
    for line in report.lines():
        log(line)


def mesh_files(paths: list[str | Path]) -> list[Path]:
    """The mesh files among ``paths``, folders searched (not recursively) for every format, sorted."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(f for f in p.iterdir() if f.suffix.lower() in FORMATS)
        elif p.exists():
            out.append(p)
        else:
            raise MeshImportError(f"no such file or folder {p}")
    if not out:
        raise MeshImportError(f"no mesh files ({', '.join(FORMATS)}) in {', '.join(map(str, paths))}")
    return out


def import_scenes(paths: list[str | Path], out: str | Path, options: ImportOptions | None = None,
                  log=print) -> list[Path]:  # fmt: skip
    """Import every mesh file of ``paths`` into ``out`` (``<name>.json.gz`` and ``index.json``); the scene files."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InvalidArgument(f"--out {out} is a file, not a folder; give a folder for the scene files (new, or one "
                              "an earlier import wrote)")  # fmt: skip
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InvalidArgument(f"--out {out}: cannot make the folder ({exc.strerror or exc}); give a folder path "
                              "you can write to") from None  # fmt: skip
    index_path = out / "index.json"
    index = json.loads(index_path.read_text()) if index_path.is_file() else {"format": "skena-scenes", "scenes": {}}
    written = []
    made: dict[str, Path] = {}
    for path in mesh_files(paths):
        reports: list[StoreyReport] = []
        try:
            scenes, notes = import_mesh(path, options, reports)
        except MeshImportError:
            for note in reports[0].file_notes if reports else []:  # what was assumed, and what each storey had
                log(f"{path.name}: {note}")
            for report in reports:
                _log_report(report, out, log)
            raise
        for note in notes:
            log(f"{path.name}: {note}")
        for report in reports:
            _log_report(report, out, log)
        for scene in scenes:
            if scene.name in made:
                raise MeshImportError(f"{made[scene.name]} and {path} both give the scene name {scene.name!r}; "
                                      "import them one at a time with --name")  # fmt: skip
            made[scene.name] = path
            file = out / f"{scene.name}.json.gz"
            scene.save(file)
            triangles = sum(len(m.faces) for m in scene.meshes)
            index["scenes"][scene.name] = {"file": file.name, "content_hash": scene.content_hash(),
                                           "rooms": len(scene.rooms), "triangles": triangles,
                                           "source": scene.source}  # fmt: skip
            log(f"{path.name} -> {file} ({triangles:,} triangles, {len(scene.rooms)} rooms from "
                f"{scene.source['rooms']}, ceiling {scene.ceiling_height:.2f} m)")  # fmt: skip
            written.append(file)
    index["scenes"] = dict(sorted(index["scenes"].items()))
    index_path.write_text(json.dumps(index, indent=1, sort_keys=True) + "\n")
    return written
