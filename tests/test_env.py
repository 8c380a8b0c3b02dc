"""The gymnasium contract: checkers, determinism, spaces, termination, info, errors."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import skena_bench
from skena_bench.config import TaskConfig
from skena_bench.env import SkeNaEnv
from skena_bench.nav import MOVE_FORWARD, STOP, TURN_LEFT
from skena_bench.sketch import GOAL_COLOR, START_COLOR
from skena_bench.sketch.topdown import STROKE_COLOR, View
from tests.conftest import env_at


def test_registered_and_passes_gymnasium_checker():
    assert skena_bench.ENV_ID in gym.registry
    env = gym.make("skena/SkeNa-v1").unwrapped
    check_env(env, skip_render_check=True)
    env.close()


@pytest.mark.filterwarnings("ignore:It seems that your observation")  # float depth in metres is intended
def test_passes_stable_baselines3_checker():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make("skena/SkeNa-v1", resolution=64).unwrapped
    sb3_check_env(env, warn=True)
    env.close()


def rollout(env, actions):
    out = []
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        out.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            break
    return out


def same_obs(a, b):
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_same_seed_same_observations_and_trajectory():
    actions = list(np.random.default_rng(3).choice([MOVE_FORWARD, MOVE_FORWARD, TURN_LEFT, 3], size=60))
    a, b = SkeNaEnv(resolution=48), SkeNaEnv(resolution=48)
    oa, ia = a.reset(seed=42)
    ob, ib = b.reset(seed=42)
    assert same_obs(oa, ob) and same_obs(ia, ib) and a.episode == b.episode
    for (o1, r1, *_, i1), (o2, r2, *_, i2) in zip(rollout(a, actions), rollout(b, actions), strict=True):
        assert same_obs(o1, o2) and r1 == r2 and same_obs(i1, i2)
    c = SkeNaEnv(resolution=48)
    c.reset(seed=43)
    assert c.episode != a.episode


def test_observation_layout():
    env = SkeNaEnv(resolution=(96, 64), rgb=True, sketch_size=128)
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert obs["depth"].shape == (64, 96, 1) and obs["rgb"].shape == (64, 96, 3)
    assert obs["sketch"].shape == (128, 128, 3) and obs["sketch"].dtype == np.uint8
    assert np.allclose(obs["pose"], 0.0)
    # The markers sit where the observation says they do, in their colours.
    for key, color in (("sketch_start", START_COLOR), ("sketch_goal", GOAL_COLOR)):
        x, y = (obs[key] * 128).astype(int)
        assert np.abs(obs["sketch"][y, x].astype(int) - color).max() < 40
    ep = env.episode
    assert 5.0 <= ep.geodesic_distance <= 30.0 and len(set(ep.rooms)) >= 2
    assert ep.geodesic_distance >= 1.1 * ep.euclidean_distance
    assert info["episode_id"] == ep.episode_id and info["collided"] is False


def test_stop_terminates_with_metrics_in_info():
    env = SkeNaEnv(resolution=32)
    env.reset(seed=2)
    obs, reward, terminated, truncated, info = env.step(STOP)
    assert terminated and not truncated
    for key in ("success", "spl", "soft_spl", "dtg", "geodesic_distance", "path_length", "collisions", "success_at"):
        assert key in info
    assert info["success"] == 0.0 and info["steps"] == 1  # d0 >= 5 m, so an instant STOP fails
    with pytest.raises(RuntimeError, match="reset"):
        env.step(TURN_LEFT)


def test_truncation_at_max_steps():
    env = SkeNaEnv(resolution=32, task=TaskConfig(max_steps=3))
    env.reset(seed=4)
    steps = rollout(env, [TURN_LEFT] * 10)
    assert len(steps) == 3
    *_, (obs, reward, terminated, truncated, info) = steps
    assert truncated and not terminated and info["success"] == 0.0 and not info["called_stop"]


@pytest.mark.parametrize("bad", [7, -1, 1.5, "forward", None])
def test_invalid_action_is_a_clear_error(bad):
    env = SkeNaEnv(resolution=32)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="invalid action"):
        env.step(bad)


def test_bad_configuration_errors():
    with pytest.raises(ValueError, match="unknown split"):
        SkeNaEnv(split="val_nowhere")
    with pytest.raises(ValueError, match="32..640"):
        SkeNaEnv(resolution=16)
    with pytest.raises(ValueError, match="renderer"):
        SkeNaEnv(renderer="vulkan").reset(seed=0)


def test_odometry_noise_changes_pose_only():
    from skena_bench.config import OdometryNoise

    exact, noisy = SkeNaEnv(resolution=32), SkeNaEnv(resolution=32, odometry_noise=OdometryNoise(0.02, 0.02))
    exact.reset(seed=9)
    noisy.reset(seed=9)
    for _ in range(5):
        e, *_ = exact.step(MOVE_FORWARD)
        n, *_ = noisy.step(MOVE_FORWARD)
    assert exact.position == noisy.position  # the true motion is the same
    assert not np.allclose(e["pose"], n["pose"])


def test_render_shows_the_layout_the_path_and_the_markers(two_rooms):
    env, _, _ = env_at(two_rooms, (1.0, 1.0), 0.0, (8.0, 2.0), resolution=32, render_mode="rgb_array")
    for _ in range(8):
        env.step(MOVE_FORWARD)
    assert env.position == (3.0, 1.0)
    frame = env.render()
    assert frame.shape == (512, 512, 3) and frame.dtype == np.uint8
    view = View.fit(two_rooms.bounds(), 512)

    def colour_at(x, y):
        col, row = view.px(x, y)
        return frame[int(round(float(row))), int(round(float(col)))].astype(int)

    path, floor, furniture = (230, 120, 20), (246, 246, 242), (150, 150, 150)
    for (x, y), colour in [
        ((1.0, 1.0), START_COLOR),
        ((2.5, 1.0), path),  # walked, past the start arrow
        ((3.0, 1.0), path),  # where the agent stands now
        ((4.0, 1.0), floor),  # not walked yet
        ((8.0, 2.0), GOAL_COLOR),
        ((-0.05, 2.0), STROKE_COLOR),  # the outer wall
        ((5.0, 3.0), STROKE_COLOR),  # the wall between the rooms
        ((5.0, 0.75), floor),  # its doorway
        ((1.5, 3.0), furniture),  # the bed
    ]:
        assert np.abs(colour_at(x, y) - colour).max() <= 10, (x, y)


def test_renderer_registry_names_and_unknown_names():
    from skena_bench.sim.renderer import RENDERER_NAMES

    assert RENDERER_NAMES == ("tiny", "egl", "fast", "embree")
    with pytest.raises(
        ValueError, match=r"unknown renderer 'fats'\. Did you mean 'fast'\? Choose one of tiny, egl, fast"
    ):
        SkeNaEnv(renderer="fats")


class ConstantDepth:
    """A toy renderer: a wall 2 m ahead everywhere."""

    supports_rgb = False
    needs_world_visuals = False
    closed = 0

    def __init__(self, world, config):
        self.config = config

    @staticmethod
    def prepare_client(client):
        pass

    @staticmethod
    def check_scene(scene):
        pass

    def render_raw(self, x, y, yaw):
        return np.full((self.config.image_height, self.config.width, 1), 2.0, dtype=np.float32)

    def render(self, x, y, yaw, rgb=False):
        from skena_bench.sim.renderer import Frame

        return Frame(depth=self.render_raw(x, y, yaw), rgb=None)

    def close(self):
        ConstantDepth.closed += 1


def test_a_registered_toy_renderer_plays_with_no_other_change(monkeypatch):
    from skena_bench.sim.renderer import RENDERERS, Renderer, RendererSpec

    monkeypatch.setitem(RENDERERS, "toy", RendererSpec(ConstantDepth, "a wall 2 m ahead"))
    env = SkeNaEnv(renderer="toy", resolution=32)
    assert env.renderer is None and env.renderer_name == "toy"
    obs, _ = env.reset(seed=0)
    assert isinstance(env.renderer, ConstantDepth) and isinstance(env.renderer, Renderer)
    assert np.all(obs["depth"] == 2.0) and env.observation_space.contains(obs)
    env.step(MOVE_FORWARD)
    env.close()
    assert ConstantDepth.closed == 1 and env.renderer is None
    with pytest.raises(
        ValueError, match="renderer='toy' renders depth only; with rgb=True use renderer='tiny' or 'egl'"
    ):
        SkeNaEnv(renderer="toy", rgb=True)


def test_episode_state_before_the_first_reset():
    env = SkeNaEnv(resolution=32)
    assert env.renderer is None and env.world is None
    for name in ("geodesic", "measure", "sketch_observation"):
        with pytest.raises(RuntimeError, match=r"call reset\(\) first"):
            getattr(env, name)
