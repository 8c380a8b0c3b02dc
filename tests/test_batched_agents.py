"""The shipped agents' batched protocol: an episode plays the same alone and in a batch, action for action, bit for bit.

A runner that plays K episodes at once calls ``reset_batch`` for the slots whose episodes begin and ``act_batch`` for
the slots that play; a slot whose episode ended is absent until it is refilled with the next episode. Here that is
simulated with one real env per slot over episodes in the test scenes, cut at different lengths so that slots end,
wait a step and refill at different times, in a slot order that changes from step to step. Every episode's actions
and trace must be what the agent gives it alone, through ``reset`` and ``act``. The traces are floats (DAGP's goals,
FloDiff's distances), so they hold the networks to the same bits, not only to the same decisions.

On this CPU (torch 2.13, MKL, oneDNN) a network's plain batched layers round differently from a batch of one; the
agents compute row by row where that happens (``skena_baselines.rowwise``), which the last tests check at 16 rows.
"""

from __future__ import annotations

import math

import pytest
import torch
from skena_baselines.rowwise import PerRow, onednn, rowwise

from skena_bench.agents import EpisodeStart, make_agent
from skena_bench.env import SkeNaEnv
from tests.conftest import make_episode

CAPS = (40, 23, 31, 17, 36, 27)
"""Steps each of the six episodes is cut at (or its STOP ends it): unequal, so that slots end at different steps."""


@pytest.fixture
def episodes(two_rooms, empty_room, thin_wall_room):
    """(scene, episode, steps cut at) of six episodes in the test scenes."""
    cases = [
        (two_rooms, (1.5, 1.0), 0.0, (8.0, 1.0)),
        (two_rooms, (8.5, 2.0), math.pi, (2.5, 1.5)),
        (empty_room, (1.0, 1.0), 0.5, (7.0, 5.0)),
        (empty_room, (6.0, 3.0), math.pi / 2, (2.0, 2.0)),
        (thin_wall_room, (2.0, 3.0), 0.0, (8.0, 3.0)),
        (thin_wall_room, (8.0, 8.0), math.pi, (2.0, 8.0)),
    ]
    return [(scene, make_episode(scene, *case), cap) for (scene, *case), cap in zip(cases, CAPS)]


def make_env(agent) -> SkeNaEnv:
    rgb = bool(getattr(agent, "rgb", False))  # the fast renderer draws depth only
    version = getattr(agent, "task_versions", (None,))[0]  # the learned agents play task v1 (the heading given)
    return SkeNaEnv(renderer="tiny" if rgb else "fast", resolution=getattr(agent, "resolution", 64),
                    sketch_size=getattr(agent, "sketch_size", 128), rgb=rgb, task_version=version)  # fmt: skip


def begin(env: SkeNaEnv, episodes, index: int) -> tuple[dict, EpisodeStart]:
    """Episode ``index`` begun in ``env``: its first observation and its start (seeded by its index, as is the
    sketch the env draws)."""
    scene, episode, _ = episodes[index]
    obs, _ = env.reset(seed=index, options={"episode": episode, "scene": scene})
    return obs, EpisodeStart(episode_id=f"e{index}", seed=1000 + index, task=env.task)


def trace_of(agent, *slot: int):
    return agent.trace(*slot) if hasattr(agent, "trace") else None


def play_alone(agent, episodes) -> list[tuple[str, object]]:
    """(actions, trace) of every episode played alone through ``reset`` and ``act``."""
    env = make_env(agent)
    out = []
    for index in range(len(episodes)):
        obs, start = begin(env, episodes, index)
        agent.reset(start)
        actions = ""
        while len(actions) < episodes[index][2]:
            action = agent.act(obs)
            actions += str(action)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
        out.append((actions, trace_of(agent)))
    env.close()
    return out


def play_batched(agent, episodes, k: int) -> list[tuple[str, object]]:
    """(actions, trace) of every episode played in ``k`` slots, as a batching runner plays them: a slot whose episode
    ended sits out one step before its refill, and the slots are listed in another order every step."""
    envs = [make_env(agent) for _ in range(k)]
    queue = list(range(len(episodes)))
    playing: dict[int, list] = {}  # slot -> [episode index, observation, actions]
    idle: list[int] = []
    out: dict[int, tuple[str, object]] = {}

    def refill(slots: list[int]) -> None:
        starts = {}
        for slot in slots:
            index = queue.pop(0)
            obs, starts[slot] = begin(envs[slot], episodes, index)
            playing[slot] = [index, obs, ""]
        agent.reset_batch(starts)

    refill(list(range(k)))
    step = 0
    while playing:
        order = sorted(playing)
        order = order[step % len(order) :] + order[: step % len(order)]
        actions = agent.act_batch({slot: playing[slot][1] for slot in order})
        assert len(actions) == len(order)
        ended = []
        for slot, action in zip(order, actions):
            entry = playing[slot]
            entry[2] += str(action)
            entry[1], _, terminated, truncated, _ = envs[slot].step(action)
            if terminated or truncated or len(entry[2]) == episodes[entry[0]][2]:
                ended.append(slot)
        for slot in ended:
            index, _, played = playing.pop(slot)
            out[index] = (played, trace_of(agent, slot))
        waited, ended = (idle, ended) if playing else (idle + ended, [])  # none left playing: no one waits
        ready = waited[: len(queue)]
        if ready:
            refill(ready)
        idle = [slot for slot in waited if slot not in ready] + ended
        step += 1
    for env in envs:
        env.close()
    return [out[index] for index in range(len(episodes))]


@pytest.mark.parametrize(("agent_name", "k"), [("random", 4), ("skenavigator", 4), ("skenavigator-depth", 3),
                                               ("skenavigator-rgbd", 3), ("flodiff", 4)])  # fmt: skip
def test_an_episode_plays_the_same_alone_and_in_a_batch(episodes, agent_name, k):
    agent, _ = make_agent(agent_name)
    alone = play_alone(agent, episodes)
    assert play_batched(agent, episodes, 1) == alone  # reset / act are the batch of one
    batched = play_batched(agent, episodes, k)
    for index, (expected, found) in enumerate(zip(alone, batched)):
        assert found == expected, f"episode {index} ({agent_name}, {k} slots)"
    assert len({actions for actions, _ in alone}) > 1  # the episodes differ: a slot mix-up would show


@pytest.mark.parametrize("agent_name", ["skenavigator", "flodiff"])
def test_sixteen_slots_that_begin_together_play_as_sixteen_episodes_alone(episodes, agent_name):
    """All slots at their first step at once (the sketches encoded together, every plan drawn together), with the
    six episodes again under other seeds: batches of up to 16 rows, short episodes."""
    agent, _ = make_agent(agent_name)
    sixteen = [(scene, episode, 6 + i % 5) for i, (scene, episode, _) in enumerate(episodes * 3)][:16]
    assert play_batched(agent, sixteen, 16) == play_alone(agent, sixteen)


def test_rowwise_layers_give_each_row_the_bits_of_a_batch_of_one():
    """Every kind of layer ``rowwise`` swaps, at the shapes the agents use, on 16 rows."""
    torch.manual_seed(0)
    layers = [
        (torch.nn.Linear(512, 256), (512,)),
        (torch.nn.Linear(32, 1), (81, 32)),
        (torch.nn.Conv2d(32, 32, 3), (32, 6, 6)),
        (torch.nn.Conv2d(16, 32, 4, stride=2), (16, 15, 15)),
        (torch.nn.Conv1d(64, 64, 3, stride=2, padding=1), (64, 8)),
        (torch.nn.Conv1d(256, 64, 1), (256, 4)),
        (torch.nn.ConvTranspose1d(64, 64, 4, stride=2, padding=1), (64, 4)),
        (torch.nn.Linear(67, 32), (81, 67)),
        (torch.nn.Linear(12, 2), (12,)),  # below the size ATen hands to MKL: looped
    ]
    with torch.inference_mode():
        for layer, shape in layers:
            x = torch.randn(16, *shape)
            alone = torch.cat([layer(x[i : i + 1]) for i in range(16)])
            assert torch.equal(rowwise(torch.nn.Sequential(layer))(x), alone), layer
        # FloDiff's U-Net convolutions in oneDNN at every batch size: a row's bits, whatever its batch
        for layer, shape in [(torch.nn.Conv1d(64, 64, 3, padding=1), (64, 8)), (torch.nn.Conv1d(2, 64, 3, padding=1),
                             (2, 8)), (torch.nn.Conv1d(128, 64, 1), (128, 4)),
                             (torch.nn.ConvTranspose1d(64, 64, 4, stride=2, padding=1), (64, 4))]:  # fmt: skip
            fast = onednn(torch.nn.Sequential(layer))
            x = torch.randn(16, *shape)
            alone = torch.cat([fast(x[i : i + 1]) for i in range(16)])
            assert torch.equal(fast(x), alone) and torch.equal(fast(x[:5]), alone[:5]), layer
            assert torch.allclose(fast(x), layer(x), atol=1e-5)  # the layer's function
        gru, x, h = torch.nn.GRU(40, 512), torch.randn(1, 16, 40), torch.randn(1, 16, 512)
        alone = [gru(x[:, i : i + 1], h[:, i : i + 1]) for i in range(16)]
        out, state = PerRow(gru, dim=1)(x, h)  # time first: the batch is dimension 1
        assert torch.equal(out, torch.cat([o for o, _ in alone], 1))
        assert torch.equal(state, torch.cat([s for _, s in alone], 1))
