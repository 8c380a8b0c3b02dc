"""Stage 1: a top-down occupancy map of the scene at agent height, then denoised into a layout.

Works on any ``Scene``: boxes and triangle meshes are rasterised by the same
slab code the navigability grid uses.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

from skena_bench.config import TaskConfig
from skena_bench.scenes.grid import FLOOR_CLEARANCE, occupancy_slice
from skena_bench.scenes.types import Scene

_TASK = TaskConfig()


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """A top-down free-space map; row index is y, column index is x, like ``NavGrid``."""

    free: np.ndarray
    """bool (H, W): floor with nothing on it at agent height."""
    x0: float
    y0: float
    cell: float

    def to_cell(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of the cell containing world point (x, y)."""
        return int(np.floor((y - self.y0) / self.cell)), int(np.floor((x - self.x0) / self.cell))

    def to_world(self, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) of cell centres (fractional cells allowed)."""
        return self.x0 + (np.asarray(cols) + 0.5) * self.cell, self.y0 + (np.asarray(rows) + 0.5) * self.cell

    def is_free(self, x: float, y: float) -> bool:
        """Whether world point (x, y) lies on free floor."""
        r, c = self.to_cell(x, y)
        return 0 <= r < self.free.shape[0] and 0 <= c < self.free.shape[1] and bool(self.free[r, c])


def occupancy_map(scene: Scene, cell: float = _TASK.grid_cell, height: float = _TASK.agent_height) -> OccupancyMap:
    """Free floor at agent height: inside the rooms (when the scene has rooms) and clear of geometry."""
    occupied, inside, x0, y0 = occupancy_slice(scene, cell, FLOOR_CLEARANCE, height)
    return OccupancyMap(free=inside & ~occupied, x0=x0, y0=y0, cell=cell)


@dataclass(frozen=True)
class DenoiseConfig:
    """How the occupancy map becomes a layout (the paper's morphological clean-up)."""

    merge_radius: float = 0.15
    """Obstacles closer than about twice this merge into one cluster (closing of the obstacle map), metres."""
    scattered_area: float = 2.5
    """Obstacle clusters smaller than this that touch no wall are dropped, m^2."""
    opening_radius: float = 0.1
    """Free-space opening radius: slivers of floor thinner than twice this vanish, metres."""


def _square(radius_cells: int) -> np.ndarray:
    # A square element keeps the right-angle corners of rooms square (a disc would round them off).
    r = max(1, radius_cells)
    return np.ones((2 * r + 1, 2 * r + 1), dtype=bool)


def denoise(occ: OccupancyMap, config: DenoiseConfig | None = None) -> OccupancyMap:
    """The layout: clustered obstacles merged, scattered ones dropped, only the largest free region kept.

    Obstacles are first closed (nearby pieces merge into clusters); clusters that are
    small and do not touch the big connected wall structure are scattered furniture
    and become floor; free space is then opened to remove slivers, and only the
    largest connected free component is kept.
    """
    cfg = config or DenoiseConfig()
    obstacles = ~occ.free
    merged = ndimage.binary_closing(obstacles, structure=_square(round(cfg.merge_radius / occ.cell)), border_value=1)
    labels, count = ndimage.label(merged)
    if count:
        sizes = ndimage.sum_labels(np.ones_like(labels), labels, index=np.arange(1, count + 1))
        structure = 1 + int(np.argmax(sizes))  # walls (and the outside) form the largest cluster
        small = sizes * occ.cell**2 < cfg.scattered_area
        drop = np.zeros(count + 1, dtype=bool)
        drop[1:] = small
        drop[structure] = False
        merged[drop[labels]] = False
    free = ~merged
    free = ndimage.binary_opening(free, structure=_square(round(cfg.opening_radius / occ.cell)))
    labels, count = ndimage.label(free)
    if count == 0:
        raise ValueError("the occupancy map has no free floor at all; is the scene empty or the agent too tall?")
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return replace(occ, free=labels == int(np.argmax(sizes)))
