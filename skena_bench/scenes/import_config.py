"""What defines a mesh import (light: the command line builds ``skena-bench scenes import``'s options from it)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from skena_bench.errors import UserError


class MeshImportError(UserError, ValueError):
    """A mesh file that cannot become a scene: unreadable, no floor, wrong units, too little free space."""


@dataclass(frozen=True)
class ImportOptions:
    """How to read a mesh file (``skena-bench scenes import`` takes one option per field)."""

    up: str = "auto"
    """Up axis of the file: y, z, or auto (y for .glb/.gltf as glTF defines, else the thinnest axis)."""
    scale: float = 1.0
    """Multiply coordinates by this to get metres (0.01 for centimetres, 0.001 for millimetres)."""
    floor: int | None = None
    """Import only this storey (0 is the lowest); None: one scene per storey."""
    house: str | None = None
    """A Matterport3D .house file with the model's regions (default: the mesh's name with .house, if present)."""
    min_floor_area: float = 4.0
    """Least upward-facing area (m^2) at one height that counts as a floor."""
    name: str | None = None
    """Scene name (default: the file's stem, with -floorK for a storey above the lowest)."""

    def check(self) -> None:
        if self.up not in ("auto", "y", "z"):
            raise MeshImportError(f"--up {self.up!r}; give y, z or auto")
        if not (self.scale > 0 and math.isfinite(self.scale)):
            raise MeshImportError(f"--scale {self.scale}; give a positive factor (0.01 for centimetres)")
        if not (self.min_floor_area >= 0 and math.isfinite(self.min_floor_area)):
            raise MeshImportError(f"--min-floor-area {self.min_floor_area}; give an area in m^2, 0 or more")
        if self.floor is not None and self.floor < 0:
            raise MeshImportError(f"--floor {self.floor}; floors count from 0, the lowest")
