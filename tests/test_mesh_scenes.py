"""Scenes made of triangle meshes: a box given as a mesh blocks the same cells as the box, solids are filled."""

from __future__ import annotations

import numpy as np
import pytest

from skena_bench.scenes import Box, Mesh, Scene, generate_apartment
from skena_bench.scenes.grid import navigability_grid, occupancy_slice
from skena_bench.scenes.meshes import mesh_scene

CELL = 0.05


POSTS = (Box(-1, -1, 0, -0.9, -0.9, 1.0), Box(5, 5, 0, 5.1, 5.1, 1.0))
"""Two small posts that fix the grid's extent (from -1.5 m with its margin) whatever else a scene holds."""


@pytest.mark.parametrize("seed", range(12))
def test_a_box_given_as_a_mesh_occupies_exactly_the_cells_of_the_box(seed):
    rng = np.random.default_rng(seed)
    x0, y0 = rng.uniform(0, 3, 2).round(3)
    w, h = rng.uniform(0.1, 2, 2).round(3)
    box = Box(x0, y0, 0.0, x0 + w, y0 + h, float(rng.uniform(0.3, 2.0)))
    boxes = Scene(name="boxes", walls=(*POSTS, box))
    meshes = mesh_scene(boxes, floor=False)
    assert not meshes.walls and meshes.meshes
    a = occupancy_slice(boxes, CELL, 0.02, 0.88)[0]
    b = occupancy_slice(meshes, CELL, 0.02, 0.88)[0]
    assert np.array_equal(a, b)


def test_an_apartment_as_meshes_has_the_same_navigability_grid():
    scene = generate_apartment(3)
    a, b = navigability_grid(scene), navigability_grid(mesh_scene(scene))
    assert np.array_equal(a.navigable, b.navigable) and np.array_equal(a.occupied, b.occupied)


def test_a_solids_inside_blocks_but_an_open_surface_blocks_only_where_it_lies():
    solid = mesh_scene(Scene(name="s", walls=(*POSTS, Box(1, 1, 0, 3, 3, 1.0))), floor=False)
    inside = occupancy_slice(solid, CELL, 0.02, 0.88)[0]
    row, col = int((2 + 1.5) / CELL), int((2 + 1.5) / CELL)  # the centre of the 2 m block (grid from -1.5 m)
    assert inside[row, col]
    # one vertical quad (a scan's wall: a surface, not a solid) from (1, 2) to (3, 2)
    wall = Mesh(np.array([[1, 2, 0], [3, 2, 0], [3, 2, 1.5], [1, 2, 1.5]], float), np.array([[0, 1, 2], [0, 2, 3]]))
    surface = Scene(name="w", walls=POSTS, meshes=(wall,))
    occupied = occupancy_slice(surface, CELL, 0.02, 0.88)[0]
    assert occupied[row, col] and not occupied[row + 4, col]  # on the wall's line, and 20 cm beside it
    assert occupied[:, col].sum() <= 2  # a line one or two cells wide, not a filled area
