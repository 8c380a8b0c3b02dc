"""Batched evaluation: K episodes per worker in lockstep give the records of one at a time, and faults stay per
episode."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from skena_bench.cli import main
from skena_bench.config import TaskConfig
from skena_bench.eval.config import auto_renderer
from skena_bench.scenes.types import Scene
from tests.conftest import evaluate, write_agent


def comparable(results: dict) -> list[dict]:
    """The records without their wall time (the one field that depends on the machine)."""
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in results["episodes"]]


@pytest.mark.parametrize("agent", ["random", "oracle"])
def test_records_are_the_same_for_any_batch_and_any_workers(tmp_path, agent):
    runs = {
        (batch, workers): evaluate(
            tmp_path, f"{batch}-{workers}.json", agent=agent, episodes=20, batch=batch, workers=workers
        )  # fmt: skip
        for batch, workers in [(1, 1), (4, 1), (4, 2)]
    }
    one = comparable(runs[1, 1])
    assert len(one) == 20 and all(r["error"] is None for r in one)
    for (batch, workers), results in runs.items():
        assert comparable(results) == one, (batch, workers)
        assert results["run"]["batch"] == batch and results["run"]["workers"] == workers
    if agent == "oracle":
        assert runs[1, 1]["aggregates"]["success"]["mean"] == 100.0


@pytest.mark.parametrize("agent", ["skenavigator", "flodiff"])
def test_the_learned_agents_play_the_same_episodes_batched(tmp_path, agent):
    """The shipped agents batch their networks over the slots; each slot's actions stay those of batch 1 (episodes
    cut at 40 steps, so that this takes seconds, not minutes)."""
    short = TaskConfig(max_steps=40)
    one = evaluate(tmp_path, "1.json", agent=agent, episodes=20, batch=1, workers=1, task=short, resolution=None)
    four = evaluate(tmp_path, "4.json", agent=agent, episodes=20, batch=4, workers=1, task=short, resolution=None)
    assert comparable(four) == comparable(one)
    assert all(r["error"] is None for r in one["episodes"]) and four["run"]["batch"] == 4


BATCHED = """
import time

class Batched:
    batch_size = 3

    def __init__(self):
        self.steps = {}

    def reset(self, start):
        self.reset_batch({0: start})

    def act(self, obs):
        return self.act_batch({0: obs})[0]

    def reset_batch(self, starts):
        for slot, start in starts.items():
            self.steps[slot] = (start.episode_id, 0)

    def act_batch(self, observations):
        for slot in observations:
            episode, n = self.steps[slot]
            self.steps[slot] = (episode, n + 1)
        ids = [self.steps[slot][0] for slot in observations]
        FAULT
        return [0 if self.steps[slot][1] > 2 else 2 for slot in observations]
"""


def batched_agent(tmp_path, fault: str = "pass") -> str:
    return f"{write_agent(tmp_path, BATCHED.replace('FAULT', fault))}:Batched"


def test_an_agent_declares_its_batch_and_the_results_file_records_it(tmp_path):
    results = evaluate(tmp_path, agent=batched_agent(tmp_path), episodes=7, workers=1)
    assert results["run"]["batch"] == 3
    assert [r["steps"] for r in results["episodes"]] == [3] * 7 and all(r["error"] is None for r in results["episodes"])


def test_an_exception_in_act_batch_fails_the_episodes_in_flight_and_the_run_goes_on(tmp_path):
    fault = "if 'val_unseen-00004' in ids: raise RuntimeError('slot fault')"
    results = evaluate(tmp_path, agent=batched_agent(tmp_path, fault), episodes=9, workers=1)
    errors = {r["index"]: r["error"] for r in results["episodes"] if r["error"]}
    # lockstep at 3: episodes 0-2, then 3-5 together; episode 4's first act fails all three in flight
    assert sorted(errors) == [3, 4, 5] and all(e.startswith("RuntimeError: slot fault") for e in errors.values())
    assert all(r["steps"] == 0 for r in results["episodes"] if r["error"])
    assert [r["steps"] for r in results["episodes"] if not r["error"]] == [3] * 6


def test_a_plain_agent_batched_fails_only_the_episode_that_raised(tmp_path):
    plain = write_agent(tmp_path, """
        class Plain:
            def reset(self, start):
                self.episode, self.n = start.episode_id, 0
            def act(self, obs):
                self.n += 1
                if self.episode == "val_unseen-00002" and self.n == 2:
                    raise ValueError("only me")
                return 0 if self.n > 3 else 2
        """)  # fmt: skip
    results = evaluate(tmp_path, agent=f"{plain}:Plain", episodes=6, batch=4, workers=1)
    assert results["run"]["batch"] == 4
    assert [bool(r["error"]) for r in results["episodes"]] == [False, False, True, False, False, False]
    assert results["episodes"][2]["error"].startswith("ValueError: only me") and results["episodes"][2]["steps"] == 1


def test_an_invalid_action_in_one_slot_fails_that_episode_only(tmp_path):
    fault = ("if 'val_unseen-00001' in ids: "
             "return [7 if self.steps[s][0] == 'val_unseen-00001' else 2 for s in observations]")  # fmt: skip
    results = evaluate(tmp_path, agent=batched_agent(tmp_path, fault), episodes=3, workers=1)
    assert [bool(r["error"]) for r in results["episodes"]] == [False, True, False]
    assert "returned invalid action 7 at step 1" in results["episodes"][1]["error"]


def test_a_wrong_number_of_actions_fails_the_batch(tmp_path):
    fault = "return [2]"
    results = evaluate(tmp_path, agent=batched_agent(tmp_path, fault), episodes=4, workers=1)
    errors = [r["error"] for r in results["episodes"]]
    assert all("act_batch returned 1 actions for 3 observations" in e for e in errors[:3])
    assert errors[3] is None or "act_batch returned" not in errors[3]  # the last episode plays alone


def test_a_step_timeout_in_act_batch_fails_the_episodes_in_flight_and_the_run_goes_on(tmp_path):
    fault = "if 'val_unseen-00003' in ids: time.sleep(60)"
    results = evaluate(tmp_path, agent=batched_agent(tmp_path, fault), episodes=6, workers=1, step_timeout=1.0)
    errors = {r["index"]: r["error"] for r in results["episodes"] if r["error"]}
    assert sorted(errors) == [3, 4, 5]
    assert all(e.startswith("Timeout: the agent's act_batch() call over 3 episodes, at step 1 ran past "
                            "--step-timeout 1 s") for e in errors.values())  # fmt: skip
    assert [r["steps"] for r in results["episodes"][:3]] == [3, 3, 3]


@pytest.mark.parametrize("batch", ["0", "-2"])
def test_a_bad_batch_is_refused_with_what_to_give(tmp_path, capsys, batch):
    code = main(["eval", "--agent", "random", "--split", "val_unseen_high", "--batch", batch, "--out",
                 str(tmp_path / "x.json")])  # fmt: skip
    assert code != 0 and "--batch" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_the_default_renderer_is_the_fastest_for_the_scenes(tmp_path, empty_room):
    results = evaluate(tmp_path, agent="random", episodes=2, workers=1, renderer="auto")
    assert results["run"]["renderer"] == "fast"  # the shipped scenes are boxes
    mesh = Scene(name="test-mesh", meshes=(_floor_mesh(),), rooms=empty_room.rooms)

    def dataset(scene: Scene, source: str):
        episodes = [SimpleNamespace(scene_id="s")]
        return SimpleNamespace(split=lambda split: SimpleNamespace(episodes=episodes),
                               manifest=SimpleNamespace(scenes={"s": SimpleNamespace(source=source)}),
                               scene=lambda scene_id: scene)  # fmt: skip

    assert auto_renderer(dataset(empty_room, "procedural"), "val_seen_low", rgb=False) == "fast"
    assert auto_renderer(dataset(empty_room, "procedural"), "val_seen_low", rgb=True) == "tiny"
    assert auto_renderer(dataset(mesh, "imported"), "val_seen_low", rgb=False) in ("embree", "tiny")


def _floor_mesh():
    import numpy as np

    from skena_bench.scenes.types import Mesh

    vertices = np.array([[0, 0, 0], [8, 0, 0], [8, 6, 0], [0, 6, 0]], dtype=np.float64)
    return Mesh(vertices=vertices, faces=np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64))


def test_the_workers_default_to_the_cores(tmp_path):
    import os

    results = evaluate(tmp_path, agent="random", episodes=2, workers=None)
    assert results["run"]["workers"] == len(os.sched_getaffinity(0))


def test_the_batch_is_not_part_of_a_runs_identity():
    """A resumed run may play on with another batch or worker count: the records do not depend on either."""
    from skena_bench.eval.config import EvalConfig

    one = EvalConfig(agent="random", split="val_unseen_high", batch=1, workers=1).identity()
    assert one == EvalConfig(agent="random", split="val_unseen_high", batch=8, workers=2).identity()
