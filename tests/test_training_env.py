"""The env as a trainer uses it: a train split that never raises, rewards as configs, labels in info."""

import math

import numpy as np
import pytest

from skena_bench.core import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from skena_bench.env import REWARDS, RewardConfig, SkeNaEnv
from skena_bench.nav.expert import greedy_action
from skena_bench.sketch.pipeline import SketchQualityError
from tests.conftest import make_episode


def test_a_train_episode_whose_sketch_fails_is_replaced_the_same_way_every_time(monkeypatch):
    """Episode 5's sketch always fails: reset(episode_index=5) plays a fixed other episode, counts it, never raises."""
    import skena_bench.sources as sources

    real = sources.draw_sketch

    def failing_for_five(scene, episode, *args, **kwargs):
        if episode.episode_id == "train-00005":
            raise SketchQualityError("start and goal not connected through the sketch's free space")
        return real(scene, episode, *args, **kwargs)

    monkeypatch.setattr(sources, "draw_sketch", failing_for_five)
    played = []
    for _ in range(2):
        env = SkeNaEnv(split="train", renderer="fast", resolution=32, sketch_style="low")
        env.reset(seed=0, options={"episode_index": 5})
        played.append((env.episode.episode_id, env.sketch_observation["sketch"].tobytes()))
        assert env.train_sketch_replacements == 1
        env.reset(options={"episode_index": 6})
        assert env.episode.episode_id == "train-00006" and env.train_sketch_replacements == 1
        env.close()
    assert played[0] == played[1] and played[0][0] == f"train-{(5 + 7919) % 54000:05d}"


def test_random_play_over_the_train_split_never_raises():
    """Both styles, random actions; the 100k-step version is benchmarks/stress_train_split.py."""
    env = SkeNaEnv(split="train", renderer="fast", resolution=32)
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    for _ in range(1500):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(4)))
        if terminated or truncated:
            env.reset()
    env.close()


# --- rewards --------------------------------------------------------------------------------------


def test_the_papers_reward_on_hand_worked_steps(empty_room):
    """r_d = 2.0 for a step that gets closer, r_i = 0.05 for the expert's action, r_s = 10 on success."""
    env = SkeNaEnv(resolution=32, reward="paper")
    episode = make_episode(empty_room, (1.0, 3.0), 0.0, (2.0, 3.0))  # the goal 1 m straight ahead
    _, info = env.reset(options={"episode": episode, "scene": empty_room})
    assert info["expert_action"] == MOVE_FORWARD  # 1 m > 0.9 m: the expert steps toward the goal
    _, reward, *_ = env.step(MOVE_FORWARD)
    assert reward == pytest.approx(2.0 + 0.05)  # closer and imitated
    _, reward, *_ = env.step(TURN_LEFT)  # the expert now says STOP (0.75 m away): no imitation, not closer
    assert reward == pytest.approx(0.0)
    _, reward, *_ = env.step(TURN_RIGHT)  # back to facing the goal; turning brings nothing
    assert reward == pytest.approx(0.0)
    _, reward, terminated, _, info = env.step(STOP)
    assert terminated and info["success"] == 1.0
    assert reward == pytest.approx(10.0 + 0.05)  # success, and STOP was the expert's action


def test_the_default_reward_is_progress_per_metre_and_a_step_cost(empty_room):
    env = SkeNaEnv(resolution=32)
    episode = make_episode(empty_room, (1.0, 3.0), 0.0, (6.0, 3.0))
    _, info = env.reset(options={"episode": episode, "scene": empty_room})
    assert "expert_action" not in info  # nothing asks for it: it is not computed
    _, reward, *_ = env.step(MOVE_FORWARD)
    assert reward == pytest.approx(0.25 - 0.01, abs=1e-3)
    _, reward, *_ = env.step(TURN_LEFT)
    assert reward == pytest.approx(-0.01)


def test_reward_presets_and_bad_names():
    assert REWARDS["paper"] == RewardConfig.paper() and REWARDS["paper"].needs_expert
    assert not RewardConfig().needs_expert
    with pytest.raises(ValueError, match="Did you mean 'paper'"):
        SkeNaEnv(reward="papr")


# --- labels ----------------------------------------------------------------------------------------


def test_labels_give_the_goal_and_the_agent_in_the_frame_of_pose(two_rooms):
    env = SkeNaEnv(resolution=32, expert_labels=True)
    heading = math.pi / 2  # facing +y
    episode = make_episode(two_rooms, (2.0, 1.0), heading, (8.0, 2.0))
    obs, info = env.reset(options={"episode": episode, "scene": two_rooms})
    # the goal is 6 m to +x and 1 m to +y: in the start frame (x forward = +y, y left = -x): (1, -6)
    assert info["goal"] == pytest.approx([1.0, -6.0], abs=1e-5)
    assert info["agent_pose"] == pytest.approx([0.0, 0.0, 0.0]) and obs["pose"] == pytest.approx(info["agent_pose"])
    assert info["expert_action"] in (MOVE_FORWARD, TURN_LEFT, TURN_RIGHT)
    obs, _, _, _, info = env.step(MOVE_FORWARD)
    assert info["agent_pose"] == pytest.approx([0.25, 0.0, 0.0], abs=1e-6)
    assert info["goal"] == pytest.approx([1.0, -6.0], abs=1e-5)  # the start frame does not move


def test_the_greedy_expert_reaches_the_goal_through_the_door(two_rooms):
    env = SkeNaEnv(resolution=32, expert_labels=True)
    episode = make_episode(two_rooms, (2.0, 2.0), math.pi, (8.0, 1.5))  # facing away, goal behind the wall
    _, info = env.reset(options={"episode": episode, "scene": two_rooms})
    for _ in range(200):
        _, _, terminated, truncated, info = env.step(info["expert_action"])
        if terminated or truncated:
            break
    assert info["success"] == 1.0 and info["collisions"] == 0
    world = env.world
    assert greedy_action(env.geodesic, *env.position, env.yaw, env.task, lambda *a: not world.path_collides(*a)) == STOP


def test_no_label_reaches_an_agent_under_the_runner(tmp_path):
    from tests.conftest import evaluate, write_agent

    path = write_agent(
        tmp_path,
        """
        EXPECTED = {"depth", "sketch", "sketch_start", "sketch_goal", "pose"}  # task v2, the default: no heading

        class Inspector:
            def reset(self, start):
                self.n = 0
            def act(self, obs):
                if set(obs) != EXPECTED:
                    raise AssertionError(f"the agent was given {sorted(obs)}")
                self.n += 1
                return 0 if self.n > 2 else 2
        """,
    )
    results = evaluate(tmp_path, agent=f"{path}:Inspector", episodes=2)
    assert results["aggregates"]["errors"] == 0
