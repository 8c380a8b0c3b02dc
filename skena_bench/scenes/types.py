"""The ``Scene`` type: static geometry, rooms and colours, with no simulator in it.

A scene is what every later stage reads: the PyBullet world builds its collision
bodies from it, the navigability grid is rasterised from it, the sketch pipeline
draws its rooms. Procedural apartments fill ``walls``/``obstacles`` with boxes;
scenes imported from real scans carry ``meshes`` instead (or as well).

Every coordinate, colour and height is rounded to 6 decimals when a Box, Room, Mesh
or Scene is made, so a scene that was generated, loaded or read from the cache holds
the same numbers as its file: the same content hash and the same grid, byte for byte.
"""

from __future__ import annotations

import gzip
import hashlib
import json
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from skena_bench.config import TaskConfig

if TYPE_CHECKING:
    from skena_bench.scenes.grid import NavGrid

_TASK = TaskConfig()
T = TypeVar("T")
Color = tuple[float, float, float]
SCENE_FORMAT_VERSION = 1


def _r(value: float) -> float:
    """``value`` rounded to 6 decimals, the lattice every scene number lies on (``_r(_r(v)) == _r(v)``)."""
    return round(float(value), 6)


def _rc(color: tuple[float, ...]) -> Color:
    """An RGB colour on the 6-decimal lattice."""
    r, g, b = (_r(c) for c in color)
    return (r, g, b)


def _snap(obj: object, **values: Any) -> None:
    """Set fields of a frozen dataclass from ``__post_init__``."""
    for name, value in values.items():
        object.__setattr__(obj, name, value)


def signed_area(points) -> float:
    """Shoelace area of a polygon given as (x, y) points: positive when counter-clockwise."""
    pts = np.asarray(points, dtype=np.float64)
    x, y = pts[:, 0], pts[:, 1]
    return float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / 2


@dataclass(frozen=True)
class Box:
    """An axis-aligned solid block: a wall piece or a piece of furniture."""

    x0: float
    y0: float
    z0: float
    x1: float
    y1: float
    z1: float
    color: Color = (0.8, 0.8, 0.8)
    """RGB in [0, 1], used by the RGB camera."""
    label: str = "wall"
    """What the block is ("wall", "bed", "wardrobe", ...)."""

    def __post_init__(self) -> None:
        # Canonical at construction, so a generated box and its saved-and-loaded copy are the
        # same numbers: the grid rasterises them with floor/ceil at cell edges, where float
        # noise like 3.1000000000000005 against 3.1 moves a whole row of cells.
        _snap(self, **{k: _r(getattr(self, k)) for k in ("x0", "y0", "z0", "x1", "y1", "z1")}, color=_rc(self.color))
        if not (self.x1 > self.x0 and self.y1 > self.y0 and self.z1 > self.z0):
            raise ValueError(f"degenerate box {self}: every max corner must exceed its min corner")

    @property
    def half_extents(self) -> tuple[float, float, float]:
        """Half sizes along x, y, z."""
        return ((self.x1 - self.x0) / 2, (self.y1 - self.y0) / 2, (self.z1 - self.z0) / 2)

    @property
    def center(self) -> tuple[float, float, float]:
        """Centre point."""
        return ((self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2, (self.z0 + self.z1) / 2)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "min": [self.x0, self.y0, self.z0],
            "max": [self.x1, self.y1, self.z1],
            "color": list(self.color),
            "label": self.label,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Box:
        """Inverse of ``to_dict``."""
        return cls(*d["min"], *d["max"], color=tuple(d["color"]), label=d["label"])


@dataclass(frozen=True)
class Room:
    """A room: an id, a type ("kitchen", ...) and its floor polygon (counter-clockwise, metres)."""

    id: int
    type: str
    polygon: tuple[tuple[float, float], ...]
    floor_color: Color = (0.6, 0.55, 0.5)
    wall_color: Color = (0.85, 0.85, 0.8)

    def __post_init__(self) -> None:
        # Canonical for the same reason as Box: the room raster must not depend on how the scene was obtained.
        _snap(
            self,
            id=int(self.id),
            polygon=tuple((_r(x), _r(y)) for x, y in self.polygon),
            floor_color=_rc(self.floor_color),
            wall_color=_rc(self.wall_color),
        )

    @property
    def area(self) -> float:
        """Floor area, m^2 (shoelace formula)."""
        return abs(signed_area(self.polygon))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "id": self.id,
            "type": self.type,
            "polygon": [list(p) for p in self.polygon],
            "floor_color": list(self.floor_color),
            "wall_color": list(self.wall_color),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Room:
        """Inverse of ``to_dict``."""
        return cls(
            id=int(d["id"]),
            type=d["type"],
            polygon=tuple((float(x), float(y)) for x, y in d["polygon"]),
            floor_color=tuple(d["floor_color"]),
            wall_color=tuple(d["wall_color"]),
        )


@dataclass(frozen=True, eq=False)
class Mesh:
    """A static triangle mesh (z up, metres), e.g. from a real scan."""

    vertices: np.ndarray
    """(N, 3) float64 vertex positions."""
    faces: np.ndarray
    """(M, 3) int64 vertex indices."""
    color: Color = (0.7, 0.7, 0.7)
    label: str = "mesh"

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=np.float64)
        f = np.asarray(self.faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"mesh needs (N,3) vertices and (M,3) faces, got {v.shape} and {f.shape}")
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError("mesh faces index vertices that do not exist")
        # Vertices on the 6-decimal lattice, as serialised, so loaded and generated meshes rasterise alike.
        _snap(self, vertices=np.round(v, 6), faces=f, color=_rc(self.color))

    def digest(self) -> str:
        """sha256 of the (already rounded) geometry."""
        h = hashlib.sha256()
        h.update(self.vertices.astype("<f8").tobytes())
        h.update(self.faces.astype("<i8").tobytes())
        return h.hexdigest()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (arrays as nested lists)."""
        return {
            "vertices": self.vertices.tolist(),
            "faces": self.faces.tolist(),
            "color": list(self.color),
            "label": self.label,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Mesh:
        """Inverse of ``to_dict``."""
        return cls(np.asarray(d["vertices"]), np.asarray(d["faces"]), tuple(d["color"]), d["label"])


@dataclass(frozen=True, eq=False)
class Scene:
    """Static geometry of one indoor scene, serialisable and content-hashed."""

    name: str
    """Unique scene id, e.g. ``proc-00017``."""
    walls: tuple[Box, ...] = ()
    """Wall pieces (doorways are the gaps between them)."""
    obstacles: tuple[Box, ...] = ()
    """Furniture and other solid blocks standing on the floor."""
    rooms: tuple[Room, ...] = ()
    """Rooms with ids, types and floor polygons (may be empty for raw scans)."""
    meshes: tuple[Mesh, ...] = ()
    """Triangle meshes, for scenes imported from real scans."""
    ceiling_height: float = 2.6
    """Height of the ceiling, metres (drawn by the cameras, not a collider)."""
    ceiling_color: Color = (0.95, 0.95, 0.95)
    source: dict[str, Any] = field(default_factory=dict)
    """Where the scene came from, e.g. ``{"generator": "procedural", "seed": 17}``."""
    _memo: dict[Any, Any] = field(default_factory=dict, init=False, repr=False, compare=False)
    """Values derived from this scene (see ``memo``); not an argument, so ``dataclasses.replace`` starts afresh."""

    def memo(self, key: Hashable, compute: Callable[[], T]) -> T:
        """``compute()``, computed the first time ``key`` is asked for, then remembered on this scene.

        For values that depend on the scene's geometry alone (grids, layouts, the hash): a scene is
        immutable, so they never go stale. Pick keys that name the computation and its parameters.
        """
        if key not in self._memo:
            self._memo[key] = compute()
        return self._memo[key]

    def __post_init__(self) -> None:
        # Boxes, rooms and meshes snap themselves; the scene's own numbers follow the same lattice.
        _snap(self, ceiling_height=_r(self.ceiling_height), ceiling_color=_rc(self.ceiling_color))

    @property
    def is_extruded(self) -> bool:
        """True when all geometry is boxes (vertical extrusions), with no meshes."""
        return not self.meshes

    @property
    def floor_area(self) -> float:
        """Total room floor area, m^2."""
        return sum(room.area for room in self.rooms)

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of everything in the scene."""
        xs: list[float] = []
        ys: list[float] = []
        for b in (*self.walls, *self.obstacles):
            xs += [b.x0, b.x1]
            ys += [b.y0, b.y1]
        for room in self.rooms:
            xs += [p[0] for p in room.polygon]
            ys += [p[1] for p in room.polygon]
        for mesh in self.meshes:
            xs += [float(mesh.vertices[:, 0].min()), float(mesh.vertices[:, 0].max())]
            ys += [float(mesh.vertices[:, 1].min()), float(mesh.vertices[:, 1].max())]
        if not xs:
            raise ValueError(f"scene {self.name!r} has no geometry")
        return min(xs), min(ys), max(xs), max(ys)

    def room_by_id(self, room_id: int) -> Room:
        """The room with this id."""
        for room in self.rooms:
            if room.id == room_id:
                return room
        raise KeyError(f"scene {self.name!r} has no room {room_id}")

    def navigability(
        self, radius: float = _TASK.agent_radius, cell: float = _TASK.grid_cell, height: float = _TASK.agent_height
    ) -> NavGrid:
        """The navigability grid for an agent of this radius and height (computed once, then cached)."""
        from skena_bench.scenes.grid import navigability_grid

        key = ("nav", round(radius, 6), round(cell, 6), round(height, 6))
        return self.memo(key, lambda: navigability_grid(self, radius=radius, cell=cell, height=height))

    # -- serialisation -------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; ``Scene.from_dict`` inverts it."""
        return {
            "format_version": SCENE_FORMAT_VERSION,
            "name": self.name,
            "walls": [b.to_dict() for b in self.walls],
            "obstacles": [b.to_dict() for b in self.obstacles],
            "rooms": [r.to_dict() for r in self.rooms],
            "meshes": [m.to_dict() for m in self.meshes],
            "ceiling_height": self.ceiling_height,
            "ceiling_color": list(self.ceiling_color),
            "source": self.source,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Scene:
        """Inverse of ``to_dict``; refuses files from a newer format."""
        version = d.get("format_version")
        if version != SCENE_FORMAT_VERSION:
            raise ValueError(
                f"scene file has format_version={version!r}; this skena-bench reads version "
                f"{SCENE_FORMAT_VERSION}. Upgrade skena-bench or regenerate the scene."
            )
        return cls(
            name=d["name"],
            walls=tuple(Box.from_dict(b) for b in d["walls"]),
            obstacles=tuple(Box.from_dict(b) for b in d["obstacles"]),
            rooms=tuple(Room.from_dict(r) for r in d["rooms"]),
            meshes=tuple(Mesh.from_dict(m) for m in d["meshes"]),
            ceiling_height=float(d["ceiling_height"]),
            ceiling_color=tuple(d["ceiling_color"]),
            source=dict(d["source"]),
        )

    def content_hash(self) -> str:
        """sha256 of the canonical serialisation: equal for equal scenes on any machine."""

        def digest() -> str:
            d = self.to_dict()
            d["meshes"] = [m.digest() for m in self.meshes]
            return hashlib.sha256(json.dumps(d, sort_keys=True, separators=(",", ":")).encode()).hexdigest()

        return self.memo("hash", digest)

    def save(self, path: str | Path) -> Path:
        """Write the scene as JSON (gzip-compressed when the name ends in .gz)."""
        path = Path(path)
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        data = text.encode()
        if path.suffix == ".gz":
            data = gzip.compress(data, mtime=0)
        path.write_bytes(data)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Scene:
        """Read a scene written by ``save``."""
        path = Path(path)
        data = path.read_bytes()
        if path.suffix == ".gz":
            data = gzip.decompress(data)
        return cls.from_dict(json.loads(data))
