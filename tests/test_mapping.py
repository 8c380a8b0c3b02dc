"""The exploration map: depth + odometry -> obstacles and explored area in the start frame."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import env_at

from skena_bench.config import CameraConfig, TaskConfig
from skena_bench.core import MOVE_FORWARD, TURN_LEFT, TURN_RIGHT
from skena_bench.errors import InvalidArgument
from skena_bench.nav.expert import ShortestPathExpert
from skena_bench.nav.mapping import (
    ExplorationMap,
    MapConfig,
    camera_rays,
    fraction_near,
    frame_map,
    iou,
    visible_ground_truth,
)

CAMERA = CameraConfig()
CONFIG = MapConfig(size=240)  # 12 m across: room for every synthetic view below
CELL = CONFIG.cell
HALF_WIDTH_AT_2M = 2.0 * math.tan(math.radians(CAMERA.hfov_degrees) / 2)


def wall_depth(distance: float, size: int = 128, ceiling: float = 2.5) -> np.ndarray:
    """Depth of a wall ``distance`` m ahead, square to the view, over a flat floor under a flat ceiling.

    Pixel (v, u) looks along image-plane offsets (u - W/2, H/2 - 1 - v) focal lengths: the renderers'
    convention (skena_bench/sim/fast_render.py, matching PyBullet's). Only the rows matter for a square wall.
    """
    f = (size / 2) / math.tan(math.radians(CAMERA.hfov_degrees) / 2)
    slope = (size / 2 - 1 - np.arange(size)) / f
    with np.errstate(divide="ignore"):
        floor = np.where(slope < 0, -CAMERA.height / slope, np.inf)
        top = np.where(slope > 0, (ceiling - CAMERA.height) / slope, np.inf)
    z = np.minimum(np.minimum(floor, top), distance)
    z = np.clip(z, CAMERA.min_depth, CAMERA.max_depth).astype(np.float32)
    return np.repeat(z[:, None], size, axis=1)[..., None]


def points(mask: np.ndarray, config: MapConfig = CONFIG) -> tuple[np.ndarray, np.ndarray]:
    """Start-frame (x, y) of the marked cells' centres."""
    return config.to_point(*np.nonzero(mask))


def test_cells_and_points_convert_both_ways_with_the_start_at_the_centre():
    assert [int(v) for v in CONFIG.to_cell(0.0, 0.0)] == [120, 120]
    row, col = CONFIG.to_cell(1.0, 0.5)  # ahead and to the left: up and left in the image
    assert row < 120 and col < 120
    rows, cols = np.meshgrid(np.arange(240), np.arange(240), indexing="ij")
    back = CONFIG.to_cell(*CONFIG.to_point(rows, cols))
    assert np.array_equal(back[0], rows) and np.array_equal(back[1], cols)
    odd = MapConfig(size=11)
    assert np.allclose(odd.to_point(5, 5), (0.0, 0.0))  # an odd map has the start at its middle cell's centre


def test_pixel_rays_follow_the_renderer_convention():
    rays = camera_rays(CAMERA, 128, 96)
    f = 64 / math.tan(math.radians(79) / 2)
    assert rays.left.shape == (128,) and rays.up.shape == (96,)
    assert rays.left[0] == pytest.approx(64 / f) and rays.left[64] == 0.0  # column 0 looks left
    assert rays.up[0] == pytest.approx(47 / f) and rays.up[47] == 0.0  # row 0 looks up
    assert camera_rays(CAMERA, 128, 96) is rays  # computed once per camera and size


def test_a_wall_two_metres_ahead_lies_on_x_equals_two_across_the_field_of_view():
    obstacles, explored = frame_map(wall_depth(2.0), (0.0, 0.0, 0.0), CONFIG)
    x, y = points(obstacles)
    assert np.all(np.abs(x - 2.0) <= CELL)
    # The wall spans 2 m * tan(hfov / 2) to each side, without gaps.
    assert y.max() == pytest.approx(HALF_WIDTH_AT_2M, abs=1.5 * CELL)
    assert y.min() == pytest.approx(-HALF_WIDTH_AT_2M, abs=1.5 * CELL)
    cols = np.unique(np.nonzero(obstacles)[1])
    assert np.array_equal(cols, np.arange(cols.min(), cols.max() + 1))
    # Explored: between the agent and the wall, inside the field of view; nothing behind either.
    ex, ey = points(explored)
    assert ex.min() >= -CELL and ex.max() <= 2.0 + CELL
    assert np.all(np.abs(ey) <= np.maximum(ex, 0) * HALF_WIDTH_AT_2M / 2 + CELL)
    inside = np.zeros_like(explored)
    gx, gy = CONFIG.to_point(*np.indices(explored.shape))
    inside[(gx > CELL) & (gx < 2.0 - CELL) & (np.abs(gy) < gx * HALF_WIDTH_AT_2M / 2 - CELL)] = True
    assert np.all(explored[inside])


def test_far_readings_explore_without_obstacles_and_too_near_readings_leave_no_trace():
    far = np.full((64, 64, 1), CAMERA.max_depth, np.float32)
    obstacles, explored = frame_map(far, (0.0, 0.0, 0.0), CONFIG)
    assert not obstacles.any()
    ex, _ = points(explored)
    assert ex.max() == pytest.approx(CAMERA.max_depth, abs=CELL)  # "nothing nearer than 5 m" still clears 5 m

    floor_only = wall_depth(100.0, size=64)  # a floor and a ceiling, no wall within range
    obstacles, explored = frame_map(floor_only, (0.0, 0.0, 0.0), CONFIG)
    assert not obstacles.any() and points(explored)[0].max() == pytest.approx(CAMERA.max_depth, abs=CELL)

    # "Something at or nearer than min_depth, somewhere on the ray": neither an obstacle nor explored space.
    near = wall_depth(2.0, size=64)
    near[:, 32:] = CAMERA.min_depth  # the right half of the image
    obstacles, explored = frame_map(near, (0.0, 0.0, 0.0), CONFIG)
    x, y = points(obstacles)
    assert np.all(np.abs(x - 2.0) <= CELL)
    assert y.min() > 0.0  # only the left half, reading 2 m, made obstacles
    assert points(explored)[1].min() > -2 * CELL and points(explored)[1].max() > 1.5  # and only it was explored
    obstacles, explored = frame_map(np.full((64, 64, 1), CAMERA.min_depth, np.float32), (0, 0, 0), CONFIG)
    assert not obstacles.any() and explored.sum() <= 1


def test_the_same_wall_seen_turned_and_moved_lands_rotated_and_shifted():
    depth = wall_depth(2.0)
    obstacles0, explored0 = frame_map(depth, (0.0, 0.0, 0.0), CONFIG)
    obstacles1, explored1 = frame_map(depth, (0.0, 0.0, math.pi / 2), CONFIG)
    # Turning left by 90 degrees turns the top-down picture (start heading up) a quarter turn anticlockwise.
    assert iou(obstacles1, np.rot90(obstacles0)) > 0.9
    assert iou(explored1, np.rot90(explored0)) > 0.97
    obstacles2, _ = frame_map(depth, (1.0, 0.5, math.pi / 2), CONFIG)
    x, y = points(obstacles2)
    assert np.all(np.abs(y - 2.5) <= CELL)
    assert x.min() == pytest.approx(1.0 - HALF_WIDTH_AT_2M, abs=1.5 * CELL)
    assert x.max() == pytest.approx(1.0 + HALF_WIDTH_AT_2M, abs=1.5 * CELL)


def test_the_map_accumulates_frames_in_place_and_resets():
    mapping = ExplorationMap(CONFIG)
    poses = [(0.0, 0.0, 0.0), (0.5, -1.0, -math.pi / 3)]
    depth = wall_depth(2.0, size=64)
    obstacles, explored = mapping.obstacles, mapping.explored
    for pose in poses:
        mapping.update(depth, np.asarray(pose, np.float32))
    frames = [frame_map(depth, pose, CONFIG) for pose in poses]
    assert mapping.obstacles is obstacles and mapping.explored is explored
    assert np.array_equal(mapping.obstacles, frames[0][0] | frames[1][0])
    assert np.array_equal(mapping.explored, frames[0][1] | frames[1][1])
    assert mapping.frames == 2 and mapping.obstacles.dtype == bool and mapping.obstacles.shape == (240, 240)
    mapping.reset()
    assert not mapping.obstacles.any() and not mapping.explored.any() and mapping.frames == 0


def test_bad_configs_and_depth_shapes_are_refused():
    with pytest.raises(InvalidArgument):
        MapConfig(cell=0.0)
    with pytest.raises(InvalidArgument):
        MapConfig(obstacle_min_height=1.0, obstacle_max_height=0.5)
    with pytest.raises(InvalidArgument, match="depth of shape"):
        frame_map(np.ones((8, 8, 3), np.float32), (0, 0, 0), CONFIG)


def test_defaults_follow_the_task():
    config, task = MapConfig(), TaskConfig()
    assert config.cell == task.grid_cell and config.camera == task.camera
    assert config.obstacle_min_height == 0.25 and config.obstacle_max_height == pytest.approx(0.95)


@pytest.mark.parametrize("renderer", ["fast", "tiny"])
def test_rendered_walls_land_on_the_rooms_walls_in_the_start_frame(empty_room, renderer):
    """Both renderers' pixel convention and the odometry's: the 8 m x 6 m room's inner faces, seen from (6, 3)
    turned 0.3 rad, then turning both ways and stepping."""
    start, heading = (6.0, 3.0), 0.3
    env, obs, _ = env_at(empty_room, start, heading, (1.0, 3.0), renderer=renderer, resolution=64)
    config = MapConfig(size=400, camera=env.task.camera)
    mapping = ExplorationMap(config)
    poses = []
    for action in (TURN_LEFT, TURN_LEFT, MOVE_FORWARD, TURN_RIGHT, TURN_RIGHT, TURN_RIGHT, TURN_RIGHT, None):
        mapping.update(obs["depth"], obs["pose"])
        poses.append(obs["pose"])
        if action is not None:
            obs, *_ = env.step(action)
    x, y = config.to_point(*np.nonzero(mapping.obstacles))
    wx = start[0] + math.cos(heading) * x - math.sin(heading) * y
    wy = start[1] + math.sin(heading) * x + math.cos(heading) * y
    to_wall = np.minimum.reduce([np.abs(wx - 8.0), np.abs(wy - 6.0), np.abs(wx), np.abs(wy)])
    assert x.size > 100 and np.all(to_wall <= CELL * math.sqrt(2))
    assert np.abs(wx - 8.0).min() <= CELL and np.abs(wy - 6.0).min() <= CELL and np.abs(wy).min() <= CELL
    free_seen, _ = visible_ground_truth(empty_room, start, heading, np.array(poses), config)
    assert iou(mapping.explored, free_seen) > 0.95
    env.close()


def test_ground_truth_sees_up_to_a_wall_and_no_further(empty_room):
    """The evaluation truth itself: facing the x = 8 wall from 2 m, the free cells seen stop at the wall."""
    free_seen, occupied_seen = visible_ground_truth(empty_room, (6.0, 3.0), 0.0, np.zeros((1, 3)), CONFIG)
    fx, fy = points(free_seen)
    ox, _ = points(occupied_seen)
    assert fx.max() <= 2.0 and fx.min() >= 0.0 and np.abs(fy).max() <= HALF_WIDTH_AT_2M
    assert free_seen.sum() * CELL**2 == pytest.approx(2.0 * HALF_WIDTH_AT_2M, rel=0.05)  # the frustum's triangle
    assert ox.size and np.all(np.abs(ox - 2.0) <= CELL)


def test_an_expert_walk_maps_the_seen_free_space_and_walls(two_rooms):
    """Walk the expert from the bedroom through the door to the kitchen and map every frame."""
    start, heading = (1.0, 1.0), 0.0
    env, obs, _ = env_at(two_rooms, start, heading, (8.5, 1.0), renderer="fast", resolution=128)
    task, world = env.task, env.world
    grid = two_rooms.navigability(task.agent_radius, task.grid_cell, task.agent_height)
    expert = ShortestPathExpert(grid, task, can_move=lambda x0, y0, x1, y1: not world.path_collides(x0, y0, x1, y1))
    config = MapConfig(size=480, camera=task.camera)
    mapping = ExplorationMap(config)
    poses = []
    done = False
    while True:
        mapping.update(obs["depth"], obs["pose"])
        poses.append(obs["pose"])
        if done:
            break
        obs, _, terminated, truncated, info = env.step(expert.act(env.geodesic, *env.position, env.yaw))
        done = terminated or truncated
    assert info["success"] == 1.0 and len(poses) > 20
    free_seen, occupied_seen = visible_ground_truth(two_rooms, start, heading, np.array(poses), config)
    explored_iou = iou(mapping.explored, free_seen)
    obstacle_iou = iou(mapping.obstacles, occupied_seen)
    precision, recall = fraction_near(mapping.obstacles, occupied_seen), fraction_near(occupied_seen, mapping.obstacles)
    print(f"explored IoU {explored_iou:.3f}, obstacle IoU {obstacle_iou:.3f}, P/R@1cell {precision:.3f}/{recall:.3f}")
    assert explored_iou > 0.9
    assert obstacle_iou > 0.3  # thin walls at 5 cm: half a cell of offset already halves a strict IoU
    assert precision > 0.9 and recall > 0.8
    # The map's free space (explored, not obstacle) keeps off the true walls and furniture.
    assert np.count_nonzero(mapping.explored & ~mapping.obstacles & occupied_seen) <= 0.05 * occupied_seen.sum()
    env.close()
