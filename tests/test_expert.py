"""The shortest-path expert solves sampled episodes; a random policy does not."""

import numpy as np
import pytest

from skena_bench.env import SkeNaEnv
from skena_bench.nav import STOP, ShortestPathExpert
from tests.conftest import make_episode


def play(env: SkeNaEnv, policy) -> dict:
    while True:
        _, _, terminated, truncated, info = env.step(policy())
        if terminated or truncated:
            return info


@pytest.fixture(scope="module")
def env():
    e = SkeNaEnv(resolution=32)
    yield e
    e.close()


def test_expert_solves_sampled_episodes(env):
    results = []
    for i in range(100):
        env.reset(seed=10_000 + i)
        expert = ShortestPathExpert(env.scene.navigability(), env.task)
        info = play(env, lambda expert=expert: expert.act(env.geodesic, *env.position, env.yaw))
        results.append((info["success"], info["spl"], info["collisions"], info["dtg"], info["called_stop"]))
    success, spl, collisions, dtg, stopped = np.array(results).T
    assert success.mean() >= 0.98
    assert spl.mean() >= 0.9
    assert collisions.sum() == 0
    assert np.all(dtg[success == 1] <= 1.0) and np.all(stopped[success == 1])


def test_random_policy_almost_never_succeeds(env):
    rng = np.random.default_rng(0)
    wins = []
    for i in range(50):
        env.reset(seed=20_000 + i)
        wins.append(play(env, lambda: int(rng.integers(4)))["success"])
    assert np.mean(wins) <= 0.02


def test_expert_goes_round_the_wall_and_stops(two_rooms):
    env = SkeNaEnv(resolution=32)
    episode = make_episode(two_rooms, (2.5, 2.0), 0.0, (8.0, 1.5))
    env.reset(options={"episode": episode, "scene": two_rooms})
    expert = ShortestPathExpert(two_rooms.navigability(), env.task)
    actions = []
    info = play(env, lambda: actions.append(expert.act(env.geodesic, *env.position, env.yaw)) or actions[-1])
    assert actions[-1] == STOP and info["success"] == 1.0 and info["collisions"] == 0
    assert info["spl"] >= 0.9
