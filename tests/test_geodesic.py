"""Geodesic distances: Euclidean on open floor, the true detour around a wall, unreachable and invalid goals."""

import math

import numpy as np
import pytest

from skena_bench.nav import GeodesicCache, GeodesicField, geodesic_distance, shortest_path
from skena_bench.nav.geodesic import UNREACHABLE
from skena_bench.scenes.types import Box, Scene
from tests.conftest import HEIGHT, box_room, outer_walls


def test_open_floor_matches_euclidean_within_two_percent(empty_room):
    grid = empty_room.navigability()
    field = GeodesicField(grid, (6.0, 3.0))
    for start in [(1.0, 1.0), (2.0, 5.0), (5.0, 3.2), (1.3, 3.0), (7.5, 5.5)]:
        euclid = math.dist(start, (6.0, 3.0))
        assert field.distance(*start) == pytest.approx(euclid, rel=0.02)


def around_tip(start, goal, tip, radius):
    """Shortest path from start to goal going round a disc of ``radius`` at ``tip`` (above both)."""
    total = 0.0
    angles = []
    for p in (start, goal):
        d = math.dist(p, tip)
        total += math.sqrt(d * d - radius * radius)
        angles.append(math.acos(radius / d))
    va = np.subtract(start, tip)
    vb = np.subtract(goal, tip)
    below = math.acos(np.dot(va, vb) / (np.linalg.norm(va) * np.linalg.norm(vb)))
    return total + radius * (2 * math.pi - below - sum(angles))


def test_detour_round_a_wall_is_the_true_detour(thin_wall_room):
    grid = thin_wall_room.navigability(radius=0.18)
    start, goal = (2.0, 2.0), (8.0, 2.0)
    d = geodesic_distance(grid, start, goal)
    # The body keeps at least 0.18 m from the wall end (5, 6); the grid's conservative
    # erosion adds up to a few centimetres.
    shortest = around_tip(start, goal, (5.0, 6.01), 0.18)
    longest = around_tip(start, goal, (5.0, 6.01), 0.26)
    assert shortest * 0.995 <= d <= longest * 1.01
    assert d > 1.7 * math.dist(start, goal)


def test_unreachable_and_invalid_goals(two_rooms):
    grid = two_rooms.navigability()
    for goal in [(1.5, 3.0), (5.0, 2.0), (20.0, 2.0)]:  # on the bed, inside the wall, outside the scene
        with pytest.raises(ValueError, match="not on navigable floor"):
            GeodesicField(grid, goal)
    field = GeodesicField(grid, (8.0, 1.0))
    assert math.isfinite(field.distance(2.0, 1.0))  # through the doorway
    assert field.distance(2.0, 1.0) > math.dist((2.0, 1.0), (8.0, 1.0))
    assert math.dist(shortest_path(field, (2.0, 1.0))[-1], (8.0, 1.0)) < grid.cell

    # The same rooms with the doorway walled up: the goal in the kitchen cannot be reached from the bedroom.
    walls = (*two_rooms.walls, Box(4.95, 0.3, 0, 5.05, 1.2, HEIGHT))
    grid = Scene(name="test-sealed", walls=walls, obstacles=two_rooms.obstacles, rooms=two_rooms.rooms).navigability()
    field = GeodesicField(grid, (8.0, 1.0))
    bedroom, kitchen = grid.navigable & (grid.room_ids == 0), grid.navigable & (grid.room_ids == 1)
    assert bedroom.any() and np.all(field.field[bedroom] == UNREACHABLE)
    assert np.isfinite(field.field[kitchen]).all()
    # distance() reads such a start as finite on purpose (the grid cannot tell a sealed room from a gap it
    # closed, see the pockets test below); whether the goal can be reached is the field's and the path's answer.
    with pytest.raises(ValueError, match="cannot reach the goal"):
        shortest_path(field, (2.0, 1.0))


def test_cache_marches_each_goal_once(empty_room):
    grid = empty_room.navigability()
    cache = GeodesicCache(max_fields=2)
    a = cache.field(grid, (3.0, 3.0))
    assert cache.field(grid, (3.0, 3.0)) is a
    cache.field(grid, (4.0, 3.0))
    cache.field(grid, (5.0, 3.0))
    assert cache.field(grid, (3.0, 3.0)) is not a  # evicted, marched again


def test_pockets_the_grid_cuts_off_still_read_finite():
    """A 0.40 m gap: the 0.36 m body squeezes through in PyBullet, the conservative grid closes it."""
    walls = outer_walls(0, 0, 8, 4) + [Box(3.95, 0, 0, 4.05, 1.8, HEIGHT), Box(3.95, 2.2, 0, 4.05, 4, HEIGHT)]
    scene = Scene(name="gap", walls=tuple(walls), rooms=(box_room(0, 0, 4, 4), box_room(4, 0, 8, 4, 1)))
    field = GeodesicField(scene.navigability(), (2.0, 2.0))
    far = field.distance(6.0, 2.0)
    assert far == pytest.approx(4.0, abs=0.1)  # the straight hop through the gap
