"""The fast column ray caster against PyBullet's TinyRenderer, and its refusals."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from skena_bench.bench import renderer_agreement
from skena_bench.env import SkeNaEnv
from skena_bench.nav import MOVE_FORWARD, TURN_LEFT, TURN_RIGHT
from skena_bench.sim.renderer import renderer_class
from tests.conftest import centre_depth, cube_mesh_scene, env_at


def test_agrees_with_the_reference_renderer():
    a = renderer_agreement(scenes=3, poses=6, resolution=64)
    assert a["pixels_within_3cm_mean"] >= 0.98
    assert a["median_abs_diff_m"] < 0.01


def test_same_observations_along_a_trajectory():
    tiny, fast = SkeNaEnv(resolution=48), SkeNaEnv(resolution=48, renderer="fast")
    o1, _ = tiny.reset(seed=5)
    o2, _ = fast.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(40):
        assert (np.abs(o1["depth"] - o2["depth"]) <= 0.03).mean() >= 0.98
        a = int(rng.choice([MOVE_FORWARD, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT]))
        o1, *_ = tiny.step(a)
        o2, *_ = fast.step(a)
    assert tiny.position == fast.position  # the same PyBullet collision world decides the motion


def test_forward_toward_wall_with_the_fast_renderer(empty_room):
    env, obs, _ = env_at(empty_room, (5.0, 3.0), 0.0, (1.0, 3.0), renderer="fast")
    assert centre_depth(obs) == pytest.approx(3.0, abs=0.02)
    obs, *_ = env.step(MOVE_FORWARD)
    assert centre_depth(obs) == pytest.approx(2.75, abs=0.02)


def test_passes_the_gymnasium_checker():
    check_env(gym.make("skena/SkeNa-v1", renderer="fast").unwrapped, skip_render_check=True)


def test_refuses_what_it_cannot_render_exactly():
    fast = renderer_class("fast")
    assert not fast.supports_rgb and not fast.needs_world_visuals
    with pytest.raises(
        ValueError, match="renderer='fast' renders depth only; with rgb=True use renderer='tiny' or 'egl'"
    ):
        SkeNaEnv(renderer="fast", rgb=True)
    scene = cube_mesh_scene()
    with pytest.raises(
        ValueError, match="renderer='fast' draws only scenes built from vertical boxes.*renderer='tiny'"
    ):
        fast.check_scene(scene)
    env = SkeNaEnv(renderer="fast")
    from tests.conftest import make_episode

    with pytest.raises(ValueError, match="triangle mesh.*renderer='tiny'"):
        env.reset(options={"episode": make_episode(scene, (3.2, 1.0), 0.0, (0.5, 0.5)), "scene": scene})
    assert env.world is None and env.renderer is None  # refused before the world was built
    env.reset(seed=0)
    with pytest.raises(ValueError, match="depth only"):
        env.renderer.render(*env.position, env.yaw, rgb=True)
