"""Vector envs: the four backends, factories and wrappers, seeds, SB3's Monitor, and val splits shared out."""

import sys
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

from skena_bench.config import TaskConfig
from skena_bench.dataset.store import Dataset
from skena_bench.env import SkeNaEnv
from skena_bench.vector import BACKENDS, SubEnvResets, make_vec_env

SHORT = replace(TaskConfig(), max_steps=2)


class Tag(gym.Wrapper):
    """Records in order which tags wrap the env (as an attribute of the outermost)."""

    def __init__(self, env, tag):
        super().__init__(env)
        self.tag = tag


def wrapper_chain(env) -> list[str]:
    names = []
    while isinstance(env, gym.Wrapper):
        names.append(env.tag if isinstance(env, Tag) else type(env).__name__)
        env = env.env
    return [*reversed(names)]


@pytest.mark.parametrize("backend", BACKENDS)
def test_vector_envs(backend):
    vec = make_vec_env(2, backend, seed=0, renderer="fast", resolution=32, task=SHORT)
    actions = np.array([1, 2])
    if backend.startswith("sb3"):
        obs = vec.reset()
        assert obs["depth"].shape == (2, 32, 32, 1) and obs["sketch"].shape == (2, 256, 256, 3)
        assert not np.array_equal(obs["sketch"][0], obs["sketch"][1])  # env i seeded with seed + i
        _, first, _, _ = vec.step(actions)
        obs, rewards, dones, infos = vec.step(actions)
        assert dones.all() and rewards.shape == (2,)
        # Monitor is on: SB3 reads these for ep_rew_mean / ep_len_mean
        assert [info["episode"]["l"] for info in infos] == [2, 2]
        assert [info["episode"]["r"] for info in infos] == pytest.approx(first + rewards, abs=1e-5)
    else:
        obs, infos = vec.reset()
        assert obs["depth"].shape == (2, 32, 32, 1) and obs["sketch"].shape == (2, 256, 256, 3)
        assert not np.array_equal(obs["sketch"][0], obs["sketch"][1])
        obs, rewards, terminated, truncated, infos = vec.step(actions)
        assert rewards.shape == (2,)
    vec.close()


def test_the_seed_argument_seeds_the_first_reset_like_a_seeded_vector_reset():
    a = make_vec_env(2, "sync", seed=7, renderer="fast", resolution=32)
    b = make_vec_env(2, "sync", renderer="fast", resolution=32)
    (obs_a, info_a), (obs_b, info_b) = a.reset(), b.reset(seed=7)
    assert list(info_a["episode_id"]) == list(info_b["episode_id"])
    assert np.array_equal(obs_a["sketch"], obs_b["sketch"])
    a.close(), b.close()


def test_env_fn_and_wrappers_in_order_with_monitor_on_the_env_for_sb3():
    wrappers = [lambda env: Tag(env, "first"), lambda env: Tag(env, "second")]
    sync = make_vec_env(1, "sync", env_fn=lambda: SkeNaEnv(renderer="fast", resolution=32), wrappers=wrappers)
    assert wrapper_chain(sync.envs[0]) == ["SubEnvResets", "first", "second"]
    dummy = make_vec_env(1, "sb3-dummy", wrappers=wrappers, renderer="fast", resolution=32)
    assert wrapper_chain(dummy.envs[0]) == ["SubEnvResets", "Monitor", "first", "second"]
    sync.close(), dummy.close()


def test_refusals_say_what_to_give():
    with pytest.raises(ValueError, match="num_envs=0; give at least 1"):
        make_vec_env(0, "sync")
    with pytest.raises(ValueError, match="unknown backend 'subproc'; choose 'sync', 'async', 'sb3', 'sb3-dummy'"):
        make_vec_env(2, "subproc")
    with pytest.raises(TypeError, match="give env_fn or SkeNaEnv keyword arguments, not both.*resolution"):
        make_vec_env(2, "sync", env_fn=SkeNaEnv, resolution=32)
    with pytest.raises(TypeError, match="wrappers must be callables"):
        make_vec_env(2, "sync", wrappers=["TimeLimit"])


@pytest.mark.parametrize("backend", ["sb3", "sb3-dummy"])
def test_sb3_backends_without_the_baselines_extra_say_what_to_install(monkeypatch, backend):
    # What an install without the extra meets: None in sys.modules fails the import, also of the
    # submodules an earlier test has imported.
    for name in {"stable_baselines3", *(m for m in sys.modules if m.startswith("stable_baselines3."))}:
        monkeypatch.setitem(sys.modules, name, None)
    message = rf"'{backend}' backend needs stable_baselines3.*pip install \"skena-bench\[baselines\]\".*or use the"
    with pytest.raises(ModuleNotFoundError, match=message):
        make_vec_env(2, backend, resolution=32)


def test_each_env_of_a_val_split_plays_its_own_slice():
    ids = [e.episode_id for e in Dataset().split("val_seen_low").episodes]
    vec = make_vec_env(2, "sync", split="val_seen_low", renderer="fast", resolution=32)
    _, infos = vec.reset(seed=0)
    assert list(infos["episode_id"]) == ids[0:2]
    _, infos = vec.reset()
    assert list(infos["episode_id"]) == ids[2:4]
    vec.close()


def test_a_slice_skips_named_episodes_and_wraps_around():
    env = SkeNaEnv(split="val_seen_low", renderer="fast", resolution=32)
    ids = [e.episode_id for e in env.dataset.split("val_seen_low").episodes]
    n = len(ids)
    sub = SubEnvResets(env, index=1, count=3)
    assert sub.reset(seed=0)[1]["episode_id"] == ids[1]
    assert sub.reset(options={"episode_index": 0})[1]["episode_id"] == ids[0]  # as asked; the slice stays
    assert sub.reset()[1]["episode_id"] == ids[4]
    last = SubEnvResets(env, index=n, count=n + 1)  # its slice starts past the end
    assert [last.reset()[1]["episode_id"] for _ in range(2)] == [ids[0], ids[(2 * n + 1) % n]]
    env.close()
    with pytest.raises(ValueError, match="sub-env index 2 outside 0..1"):
        SubEnvResets(SkeNaEnv(), index=2, count=2)
