"""Physical consistency of the world and its sensors, on tiny scenes made here."""

import math

import numpy as np
import pytest

from skena_bench.config import TaskConfig
from skena_bench.nav import MOVE_FORWARD, TURN_LEFT, TURN_RIGHT
from skena_bench.scenes.types import Box, Scene
from skena_bench.sim import World
from skena_bench.sim.renderer import RENDERER_NAMES, Frame, Renderer, make_renderer, renderer_class
from skena_bench.sim.world import MAX_COMPOUND_SHAPES, clearance
from tests.conftest import centre_depth, env_at


def test_forward_toward_wall_lowers_centre_depth_by_a_step(empty_room):
    # Facing +x from x = 5: the wall face at x = 8 is 3 m ahead.
    env, obs, _ = env_at(empty_room, (5.0, 3.0), 0.0, (1.0, 3.0))
    assert centre_depth(obs) == pytest.approx(3.0, abs=0.02)
    for _ in range(4):
        before = centre_depth(obs)
        obs, _, _, _, info = env.step(MOVE_FORWARD)
        assert not info["collided"]
        assert before - centre_depth(obs) == pytest.approx(0.25, abs=0.02)


def test_depth_is_clipped_to_the_task_range(empty_room):
    env, obs, _ = env_at(empty_room, (0.5, 3.0), 0.0, (4.0, 3.0))  # 7.5 m to the far wall
    assert obs["depth"].max() == pytest.approx(5.0)
    env, obs, _ = env_at(empty_room, (0.25, 3.0), math.pi, (4.0, 3.0))  # 0.25 m from the wall
    assert centre_depth(obs) == pytest.approx(0.5)
    assert obs["depth"].dtype == np.float32 and obs["depth"].shape == (128, 128, 1)


def test_twelve_turns_bring_back_the_same_image(two_rooms):
    env, obs, _ = env_at(two_rooms, (2.5, 1.5), 0.7, (8.0, 1.0))
    first = obs["depth"].copy()
    for k in range(12):
        obs, *_ = env.step(TURN_LEFT)
        if k < 11:
            assert not np.array_equal(obs["depth"], first)
    assert np.array_equal(obs["depth"], first)
    assert obs["pose"][2] == pytest.approx(0.0, abs=1e-6)


def test_odometry_follows_the_moves(empty_room):
    env, obs, _ = env_at(empty_room, (2.0, 2.0), 0.3, (6.0, 4.0))
    assert np.allclose(obs["pose"], 0.0)
    for a in [MOVE_FORWARD] * 4 + [TURN_LEFT] * 3 + [MOVE_FORWARD] * 2 + [TURN_RIGHT]:
        obs, *_ = env.step(a)
    # 1 m forward, then 90 degrees left and 0.5 m, then 30 degrees back right.
    assert obs["pose"] == pytest.approx([1.0, 0.5, math.radians(60)], abs=1e-5)


def test_blocked_move_stays_put_and_counts_a_collision(empty_room):
    env, obs, _ = env_at(empty_room, (0.35, 3.0), math.pi, (4.0, 3.0))
    obs, _, _, _, info = env.step(MOVE_FORWARD)  # would put the body 0.1 m into the wall
    assert info["collided"] and env.position == (0.35, 3.0)
    assert np.allclose(obs["pose"], 0.0)
    obs, _, _, _, info = env.step(TURN_LEFT)
    assert not info["collided"]


def test_random_walk_never_enters_an_obstacle(two_rooms):
    task = TaskConfig(max_steps=5000)
    env, _, _ = env_at(two_rooms, (2.5, 1.5), 0.0, (8.0, 1.0), task=task)
    rng = np.random.default_rng(0)
    collisions = 0
    for _ in range(2000):
        before = env.position
        _, _, terminated, truncated, info = env.step(
            int(rng.choice([MOVE_FORWARD, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT]))
        )
        assert not (terminated or truncated)
        if info["collided"]:
            collisions += 1
            assert env.position == before
        assert clearance(two_rooms, *env.position) >= task.agent_radius - 1e-4
    assert collisions > 20  # the walk did press against walls and furniture
    assert env.measure.collisions == collisions


def test_world_collision_query_matches_geometry(two_rooms):
    world = World(two_rooms)
    assert world.collides(0.1, 2.0)  # overlapping the left wall
    assert not world.collides(0.3, 2.0)
    assert world.collides(1.5, 3.0)  # on the bed: low furniture blocks the body too
    assert not world.collides(5.0, 0.75)  # in the doorway
    assert world.path_collides(4.0, 2.0, 6.0, 2.0)  # through the wall between the rooms
    world.close()


def test_rgb_camera_sees_wall_colours(empty_room):
    env, obs, _ = env_at(empty_room, (5.0, 3.0), 0.0, (1.0, 3.0), rgb=True)
    rgb = obs["rgb"]
    assert rgb.dtype == np.uint8 and rgb.shape == (128, 128, 3)
    r, g, b = rgb[60:68, 60:68].reshape(-1, 3).mean(axis=0)
    assert r > 100 and g > 100 and b < 0.5 * r  # the +x wall is yellow
    assert env.observation_space.contains(obs)


@pytest.mark.parametrize("name", RENDERER_NAMES)
def test_every_registered_renderer_satisfies_the_protocol(name, empty_room):
    cls = renderer_class(name)
    assert isinstance(cls.supports_rgb, bool) and isinstance(cls.needs_world_visuals, bool)
    cls.check_scene(empty_room)  # every renderer draws a box room
    try:
        world = World(empty_room, visuals=cls.needs_world_visuals, prepare=cls.prepare_client)
    except RuntimeError as exc:  # egl where the machine has no EGL: the clear refusal
        assert name == "egl" and "renderer='tiny'" in str(exc)
        return
    renderer = make_renderer(name, world, TaskConfig().with_resolution(32).camera)
    assert isinstance(renderer, Renderer)
    frame = renderer.render(5.0, 3.0, 0.0, rgb=cls.supports_rgb)
    renderer.render_raw(5.0, 3.0, 0.0)
    renderer.close()
    world.close()
    assert isinstance(frame, Frame) and frame.depth.shape == (32, 32, 1) and frame.depth.dtype == np.float32
    assert (frame.rgb is not None and frame.rgb.dtype == np.uint8) == cls.supports_rgb
    assert frame.depth[14:18, 14:18].mean() == pytest.approx(3.0, abs=0.05)  # the +x wall, 3 m ahead


def test_egl_refuses_a_world_built_without_its_plugin(empty_room):
    """PyBullet's EGL plugin draws only bodies created after it was loaded: an unprepared world is refused."""
    from skena_bench.sim.camera import EGLCamera

    world = World(empty_room)
    with pytest.raises(RuntimeError, match="prepare=EGLCamera.prepare_client"):
        EGLCamera(world, TaskConfig().camera)
    world.close()


def test_every_box_of_a_scene_with_more_boxes_than_a_pybullet_compound_holds_collides():
    """PyBullet drops the children of a compound shape beyond its 16th without a word: a scene of 40 walls
    (a real apartment has 30 walls and 17 pieces of furniture) must collide with every one of them."""
    walls = tuple(Box(float(i), 0.0, 0.0, i + 0.1, 1.0, 2.0) for i in range(40))
    world = World(Scene(name="many", walls=walls), TaskConfig())
    assert len(walls) > MAX_COMPOUND_SHAPES
    missed = [i for i, b in enumerate(walls) if not world.collides(b.x0 + 0.05, 0.5)]
    assert missed == []
    assert world.path_collides(35.5, 0.5, 36.5, 0.5)  # a move through the 37th wall is blocked
    world.close()
