"""Scenes: the ``Scene`` type, procedural apartments and the navigability grid (no PyBullet here)."""

from skena_bench.scenes.grid import NavGrid, navigability_grid
from skena_bench.scenes.procedural import ApartmentConfig, generate_apartment
from skena_bench.scenes.types import Box, Mesh, Room, Scene

__all__ = ["ApartmentConfig", "Box", "Mesh", "NavGrid", "Room", "Scene", "generate_apartment", "navigability_grid"]
