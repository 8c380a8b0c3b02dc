"""What an import found in one storey, for a person to check before building episodes on it.

``StoreyReport`` holds the numbers (floor, free floor, navigable area, rooms, connected regions, what was ignored)
and, for a refused storey, the cause; ``lines()`` says them in a few lines, printed by ``skena-bench scenes import``
on success and on refusal alike, and ``figure()`` draws the navigable grid over the storey's top-down geometry (a
wrong scale or up axis shows at once).

Regions are the 4-connected components of the navigable grid, the grid's own connectivity (``GeodesicField``): the
largest is where episodes are drawn; every other one of ``MIN_ISLAND`` m^2 or more is an island an episode never
reaches (most often rooms behind a closed door panel, named by the rooms it lies in). Navigable cells outside the
walls' outline (the outline of the geometry with door-wide gaps closed, ``DOOR_GAP``) are flagged: a floor slab that
overhangs the walls, a balcony or a terrace; they are navigable all the same.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import ndimage

MIN_ISLAND = 0.5
"""Regions smaller than this (m^2) are counted as tiny islands, not listed one by one."""
DOOR_GAP = 1.2
"""Gaps in the walls up to this wide (metres) are closed when finding the walls' outline (a door left open)."""


@dataclass(frozen=True)
class Region:
    """A connected region of the navigable grid."""

    area: float
    """m^2."""
    rooms: tuple[int, ...]
    """Ids of the rooms it lies in (most cells first)."""
    outside_walls: float
    """m^2 of it outside the walls' outline."""
    centre: tuple[float, float]
    """A cell of it (world metres)."""


@dataclass
class StoreyReport:
    """One storey's import, measured (module docstring)."""

    name: str
    floor_height: float
    """Height of the floor in the file's frame (metres, after ``--up`` and ``--scale``)."""
    extent: tuple[float, float, float]
    """The storey's size, metres (x, y, z)."""
    floor_area: float = 0.0
    """m^2 under an upward-facing triangle at floor height."""
    free_area: float = 0.0
    """m^2 of that floor with no geometry between the step height and the agent's height."""
    shrunk_area: float = 0.0
    """m^2 of the free floor shrunk by the agent's radius: what an agent's centre can reach."""
    navigable_area: float = 0.0
    """m^2 navigable in the scene's navigability grid (the env's), 0 for a refused storey."""
    rooms: int = 0
    regions: list[Region] = field(default_factory=list)
    """Largest first."""
    tiny_islands: tuple[int, float] = (0, 0.0)
    """(count, m^2) of regions under ``MIN_ISLAND``."""
    ignored: list[str] = field(default_factory=list)
    """What the import left out, in words."""
    refusal: str | None = None
    """Why the storey gives no scene; None when it does."""
    figure_path: Path | None = None
    file_notes: list[str] = field(default_factory=list, repr=False)
    """The notes on the whole file (up axis, floors found), shared by its storeys' reports."""
    layers: tuple | None = field(default=None, repr=False)
    """(floor, occupied, navigable, (x0, y0, cell)) for ``figure``: set by the import."""

    def lines(self) -> list[str]:
        """The report in words, a line each."""
        x, y, z = self.extent
        out = [f"{self.name}: {'REFUSED' if self.refusal else 'imported'}, {x:.1f} x {y:.1f} x {z:.1f} m, floor at "
               f"{self.floor_height:.2f} m"]  # fmt: skip
        if self.refusal:
            out.append(f"  cause: {self.refusal}")
        out.append(f"  floor {self.floor_area:.1f} m^2, free of obstacles {self.free_area:.1f} m^2, reachable by an "
                   f"agent's centre {self.shrunk_area:.1f} m^2")  # fmt: skip
        if not self.refusal:
            ratio = self.navigable_area / self.shrunk_area if self.shrunk_area else math.nan
            out.append(f"  navigable {self.navigable_area:.1f} m^2 ({ratio:.0%} of the reachable floor), "
                       f"{self.rooms} room(s)")  # fmt: skip
        if self.regions:
            main = self.regions[0]
            out.append(f"  episodes are drawn in the largest region, {main.area:.1f} m^2" + _outside(main))
            for island in self.regions[1:]:
                where = ", ".join(f"room {r}" for r in island.rooms) or "no room"
                out.append(f"  island of {island.area:.1f} m^2 at ({island.centre[0]:.1f}, {island.centre[1]:.1f}) "
                           f"in {where}: no episode reaches it (a closed door?)" + _outside(island))  # fmt: skip
        count, area = self.tiny_islands
        if count:
            out.append(f"  {count} tiny island(s) under {MIN_ISLAND} m^2, {area:.2f} m^2 in all")
        out += [f"  ignored: {item}" for item in self.ignored]
        if self.figure_path is not None:
            out.append(f"  figure: {self.figure_path}")
        return out

    def measure_regions(self, navigable: np.ndarray, occupied: np.ndarray, room_ids: np.ndarray | None,
                        lattice: tuple[float, float, float]) -> None:  # fmt: skip
        """Fill ``regions`` and ``tiny_islands`` from a navigable mask on the lattice (x0, y0, cell)."""
        x0, y0, cell = lattice
        labels, count = ndimage.label(navigable)
        if count == 0:
            return
        outline = walls_outline(occupied, cell)
        sizes = np.bincount(labels.ravel(), minlength=count + 1)
        outside = np.bincount(labels[~outline].ravel(), minlength=count + 1)
        tiny = [k for k in range(1, count + 1) if sizes[k] * cell * cell < MIN_ISLAND]
        self.tiny_islands = (len(tiny), float(sizes[tiny].sum() * cell * cell))
        for k in sorted(set(range(1, count + 1)) - set(tiny), key=lambda k: -sizes[k]):
            rows, cols = np.nonzero(labels == k)
            rooms: tuple[int, ...] = ()
            if room_ids is not None:
                ids, counts = np.unique(room_ids[rows, cols], return_counts=True)
                rooms = tuple(int(i) for i in ids[np.argsort(-counts)] if i >= 0)
            middle = len(rows) // 2
            centre = (x0 + (cols[middle] + 0.5) * cell, y0 + (rows[middle] + 0.5) * cell)
            self.regions.append(Region(float(sizes[k] * cell * cell), rooms, float(outside[k] * cell * cell), centre))

    def figure(self, out: str | Path, floor: np.ndarray, occupied: np.ndarray, navigable: np.ndarray,
               lattice: tuple[float, float, float]) -> Path:  # fmt: skip
        """Write the PNG: the storey from above (floor light, geometry in the agent's slab dark), the largest
        navigable region green, islands orange, navigable floor outside the walls red; axes in metres."""
        from skena_bench.plotting import pyplot, save_figure

        x0, y0, cell = lattice
        image = np.ones((*floor.shape, 3))
        image[floor] = (0.85, 0.85, 0.8)
        image[occupied] = (0.25, 0.25, 0.3)
        labels, count = ndimage.label(navigable)
        if count:
            largest = np.argmax(np.bincount(labels.ravel())[1:]) + 1
            image[navigable] = (0.95, 0.6, 0.2)
            image[labels == largest] = (0.35, 0.7, 0.35)
            image[navigable & ~walls_outline(occupied, cell)] = (0.85, 0.2, 0.2)
        plt = pyplot()
        h, w = floor.shape
        fig, ax = plt.subplots(figsize=(min(12.0, 3.0 + w / 40), min(12.0, 3.0 + h / 40)))
        ax.imshow(image, origin="lower", extent=(x0, x0 + w * cell, y0, y0 + h * cell), interpolation="nearest")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        status = "refused" if self.refusal else f"navigable {self.navigable_area:.1f} m^2"
        key = "green: episodes, orange: islands, red: outside the walls, dark: obstacles"
        ax.set_title(f"{self.name}: floor {self.floor_area:.1f} m^2, {status}\n{key}", fontsize=9)
        self.figure_path = save_figure(fig, out)
        return self.figure_path


def _outside(region: Region) -> str:
    if region.outside_walls < MIN_ISLAND:
        return ""
    return f"; {region.outside_walls:.1f} m^2 of it lies outside the walls (an overhanging floor slab, a balcony?)"


def walls_outline(occupied: np.ndarray, cell: float) -> np.ndarray:
    """bool: the cells inside the walls' outline, the occupied cells with gaps up to ``DOOR_GAP`` closed, then
    their holes filled (``DOOR_GAP`` / 2 of padding keeps the closing off the grid's edge)."""
    reach = max(1, int(math.ceil(DOOR_GAP / 2 / cell)))
    padded = np.pad(occupied, reach + 1)
    disk = np.hypot(*np.mgrid[-reach : reach + 1, -reach : reach + 1]) <= reach
    closed = ndimage.binary_closing(padded, structure=disk)
    return ndimage.binary_fill_holes(closed)[reach + 1 : -reach - 1, reach + 1 : -reach - 1]
