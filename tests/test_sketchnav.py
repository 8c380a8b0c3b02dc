"""sketchnav, the training-free navigator: it reaches goals with a faithful sketch, recovers a sketch's scale, is
deterministic under a seed and refuses unreadable sketches with a message that says what is wrong."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from skena_baselines.sketchnav.agent import SketchNavAgent
from skena_baselines.sketchnav.belief import TransformBelief
from skena_baselines.sketchnav.sketchmap import SketchUnreadable, read_sketch

from skena_bench.agents import EpisodeStart
from skena_bench.env import SkeNaEnv
from tests.conftest import make_episode


def play(env: SkeNaEnv, agent: SketchNavAgent, obs: dict, seed: int = 0, edit=None) -> tuple[dict, list[int]]:
    agent.reset(EpisodeStart(episode_id=env.episode.episode_id, seed=seed, task=env.task))
    actions = []
    while True:
        actions.append(agent.act(edit(obs) if edit else obs))
        obs, _, terminated, truncated, info = env.step(actions[-1])
        if terminated or truncated:
            return info, actions


@pytest.fixture(scope="module")
def env():
    # fresh episodes in procedural apartments, drawn faithfully, the heading given (task v1; without it below)
    e = SkeNaEnv(sketch_style="low", resolution=64, task_version="1")
    yield e
    e.close()


def test_a_faithful_sketch_leads_to_the_goal(env):
    agent = SketchNavAgent()
    results = []
    for seed in range(4):
        obs, _ = env.reset(seed=seed)
        info, _ = play(env, agent, obs, seed)
        results.append((info["success"], info["dtg"], info["steps"]))
    assert all(success == 1.0 for success, _, _ in results), results


def scaled(obs: dict, factor: float) -> dict:
    """The observation's sketch redrawn ``factor`` times larger about the start marker (the markers moved too)."""
    size = obs["sketch"].shape[0]
    start = obs["sketch_start"].astype(np.float64) * size
    m = np.array([[factor, 0, (1 - factor) * start[0]], [0, factor, (1 - factor) * start[1]]])
    image = cv2.warpAffine(obs["sketch"], m, (size, size), flags=cv2.INTER_NEAREST, borderValue=(255, 255, 255))
    goal = (obs["sketch_goal"].astype(np.float64) * size - start) * factor + start
    return {**obs, "sketch": image, "sketch_goal": (goal / size).astype(np.float32)}


def test_a_sketch_drawn_at_1_3_times_the_scale_has_its_scale_found_within_10_percent(env, two_rooms):
    # the two rooms (10 m x 4 m) drawn faithfully, then enlarged 1.3 times: the belief starts from the prior's
    # median scale and must find the sketch's own after the look around at the start
    obs, _ = env.reset(seed=0, options={"episode": make_episode(two_rooms, (2.0, 1.0), 0.0, (8.5, 1.0)),
                                        "scene": two_rooms})  # fmt: skip
    size = obs["sketch"].shape[0]
    true_scale = np.linalg.norm((obs["sketch_goal"] - obs["sketch_start"]) * size) / 6.5  # pixels per metre
    big = scaled(obs, 1.3)
    agent = SketchNavAgent()
    agent.reset(EpisodeStart(episode_id="scaled", seed=0, task=env.task))
    for _ in range(env.task.turns_per_revolution + 1):  # the look around, then the first move
        action = agent.act(big)
        obs, *_ = env.step(action)
        big = scaled(obs, 1.3)
    estimate = agent._ep.belief.scale()
    assert estimate == pytest.approx(1.3 * true_scale, rel=0.10)
    assert abs(estimate / true_scale - 1.0) > 0.2  # it moved off the unscaled answer


def test_the_same_seed_gives_the_same_trajectory(env):
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=7)
        info, actions = play(env, SketchNavAgent(), obs, seed=7)
        runs.append((actions, info["dtg"]))
    assert runs[0] == runs[1]


def blank(obs: dict) -> dict:
    return {**obs, "sketch": np.full_like(obs["sketch"], 255)}


def test_a_blank_sketch_or_missing_markers_are_refused_with_what_is_wrong(env):
    obs, _ = env.reset(seed=1)
    with pytest.raises(SketchUnreadable, match="shows no walls"):
        read_sketch(blank(obs))
    with pytest.raises(SketchUnreadable, match="no 'sketch_goal'"):
        read_sketch({k: v for k, v in obs.items() if k != "sketch_goal"})
    with pytest.raises(SketchUnreadable, match=r"sketch_start=\[nan"):
        read_sketch({**obs, "sketch_start": np.array([np.nan, 0.5], dtype=np.float32)})
    with pytest.raises(SketchUnreadable, match="uint8"):
        read_sketch({**obs, "sketch": obs["sketch"].astype(np.float32)})
    agent = SketchNavAgent()
    agent.reset(EpisodeStart(episode_id="blank", seed=0, task=env.task))
    with pytest.raises(SketchUnreadable):  # the runner records it as the episode's error: no hang, no guess
        agent.act(blank(obs))
    with pytest.raises(ValueError, match="no checkpoint"):
        SketchNavAgent(checkpoint="model.pt")


def test_without_a_heading_the_belief_finds_the_rotation(env, two_rooms):
    # the start faces +y in the world, so the sketch's forward is up: a 90 degree rotation to find
    obs, _ = env.reset(seed=0, options={"episode": make_episode(two_rooms, (2.0, 1.5), math.pi / 2, (8.5, 1.0)),
                                        "scene": two_rooms})  # fmt: skip
    heading = float(obs["sketch_heading"][0])
    agent = SketchNavAgent()
    info, _ = play(env, agent, obs, edit=lambda o: {k: v for k, v in o.items() if k != "sketch_heading"})
    belief: TransformBelief = agent._ep.belief
    assert belief.sketch.heading is None
    # with no heading the base is h = 0 and the rotation delta acts on pixels (rows grow downward): R(delta) B(0)
    # equals B(h) for delta = -h
    found = belief.best[3]
    assert abs(math.remainder(found + heading, 2 * math.pi)) < math.radians(8)
    assert info["success"] == 1.0


def test_a_scene_given_as_meshes_is_navigated_as_its_boxes_are(two_rooms):
    # the two rooms imported as triangle meshes (what a user's .glb becomes): the same sketch, the same way through
    from skena_bench.scenes.meshes import mesh_scene

    meshes = mesh_scene(two_rooms)
    env = SkeNaEnv(sketch_style="low", resolution=64, task_version="1")  # tiny renderer: PyBullet rays on the meshes
    obs, _ = env.reset(seed=0, options={"episode": make_episode(meshes, (2.0, 2.0), 0.0, (8.0, 1.5)),
                                        "scene": meshes})  # fmt: skip
    info, _ = play(env, SketchNavAgent(), obs)
    env.close()
    assert info["success"] == 1.0
