"""The sketch-shuffle control (SPEC section 7): each episode played with another episode's sketch of its split."""

import json
import warnings
from collections import Counter

import numpy as np
import pandas as pd
import pytest

from skena_bench.cli import main
from skena_bench.dataset.store import Dataset
from skena_bench.env import SkeNaEnv, sketch_derangement
from skena_bench.errors import InvalidArgument
from skena_bench.eval.leaderboard import write_leaderboard
from skena_bench.eval.runner import EvalConfig, RunError, read_sidecar, sidecar_path
from skena_bench.eval.sidecar import append_line
from tests.conftest import evaluate, make_episode, write_agent
from tests.test_results import SPLIT, embedded_block, split_run, write

SKETCH_KEYS = ("sketch", "sketch_start", "sketch_goal", "sketch_heading")


@pytest.fixture(scope="module")
def episodes():
    return Dataset().split(SPLIT).episodes


# --- the permutation ----------------------------------------------------------------------------


def test_the_shuffle_is_a_fixed_cross_scene_derangement_of_the_split(episodes):
    scenes = [e.scene_id for e in episodes]
    p = sketch_derangement(scenes)
    assert sorted(p.tolist()) == list(range(len(episodes)))  # a permutation: every sketch shown once
    assert not np.any(p == np.arange(len(p)))  # no episode keeps its own sketch
    assert all(scenes[i] != scenes[p[i]] for i in range(len(p)))  # nor a sketch of its own scene
    assert np.array_equal(p, sketch_derangement(scenes))  # fixed: the same split gives the same control
    seen = [e.scene_id for e in Dataset().split("val_seen_low").episodes]
    q = sketch_derangement(seen)
    assert all(seen[i] != seen[q[i]] for i in range(len(q)))


@pytest.mark.parametrize("scenes", [["a", "b"], ["a"] * 5, ["a"] * 6 + ["b"] * 2, ["a", "a", "b"]])
def test_without_enough_other_scenes_it_is_still_a_derangement(scenes):
    p = sketch_derangement(scenes)
    assert sorted(p.tolist()) == list(range(len(scenes))) and not np.any(p == np.arange(len(p)))
    # as many episodes as possible get another scene's sketch: all those of the smaller scenes, and as many
    # of the dominant scene's as the others have sketches to give
    counts = Counter(scenes)
    others = len(scenes) - max(counts.values())
    crossing = sum(scenes[i] != scenes[p[i]] for i in range(len(p)))
    assert crossing == min(len(scenes), 2 * others)


def test_a_single_episode_has_no_other_sketch():
    with pytest.raises(InvalidArgument, match="at least 2 episodes"):
        sketch_derangement(["a"])


# --- the env ---------------------------------------------------------------------------------------------


def test_the_shuffled_env_shows_the_partner_sketch_and_keeps_the_episode(episodes):
    normal = SkeNaEnv(split=SPLIT, resolution=32, renderer="fast")
    shuffled = SkeNaEnv(split=SPLIT, resolution=32, renderer="fast", sketch_shuffle=True)
    p = shuffled.sketch_permutation
    assert normal.sketch_permutation is None and not normal.sketch_shuffle
    try:
        for i in (0, 1, 57, 399):
            obs, info = shuffled.reset(seed=0, options={"episode_index": i})
            own, own_info = normal.reset(seed=0, options={"episode_index": i})
            partner, _ = normal.reset(seed=0, options={"episode_index": int(p[i])})
            for key in SKETCH_KEYS:  # the sketch is the partner's (no heading under task v2) ...
                assert (key in obs) == (key in partner) and np.array_equal(obs.get(key), partner.get(key)), key
            assert not np.array_equal(obs["sketch"], own["sketch"])
            # ... the episode, the view and the labels are the episode's own
            assert np.array_equal(obs["depth"], own["depth"]) and np.array_equal(obs["pose"], own["pose"])
            assert info["episode_id"] == own_info["episode_id"] == episodes[i].episode_id
            assert np.array_equal(info["goal"], own_info["goal"])
            assert info["distance_to_goal"] == own_info["distance_to_goal"]
            assert info["sketch_episode_id"] == episodes[p[i]].episode_id == shuffled.sketch_episode.episode_id
            assert shuffled.episode == episodes[i] and "sketch_episode_id" not in own_info
    finally:
        normal.close()
        shuffled.close()


def test_the_shuffle_is_refused_where_there_is_no_split_sketch_to_swap(two_rooms):
    with pytest.raises(InvalidArgument, match="sketch_shuffle=True with split=None.*val_seen_low"):
        SkeNaEnv(sketch_shuffle=True)
    with pytest.raises(InvalidArgument, match="split='train'"):
        SkeNaEnv(split="train", sketch_shuffle=True)
    env = SkeNaEnv(split=SPLIT, resolution=32, renderer="fast", sketch_shuffle=True)
    episode = make_episode(two_rooms, (1.0, 1.0), 0.0, (8.0, 1.0))
    with pytest.raises(InvalidArgument, match="no shuffled partner.*episode_index"):
        env.reset(options={"episode": episode, "scene": two_rooms})
    with pytest.raises(RunError, match="--sketch-shuffle with --split train"):
        EvalConfig(agent="random", split="train", sketch_shuffle=True).check()


# --- the runner ---------------------------------------------------------------------------------


def strip(records):
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in records]


def test_an_eval_run_records_the_control_and_the_oracle_scores_the_same(tmp_path, capsys):
    out = tmp_path / "shuffled.json"
    args = ["eval", "--agent", "oracle", "--split", SPLIT, "--episodes", "3", "--resolution", "32", "--quiet",
            "--out", str(out), "--sketch-shuffle"]  # fmt: skip
    assert main(args) == 0
    assert "sketch-shuffle control" in capsys.readouterr().out
    shuffled = json.loads(out.read_text())
    assert shuffled["run"]["sketch_shuffle"] is True
    normal = evaluate(tmp_path, "normal.json", agent="oracle", episodes=3)
    assert normal["run"]["sketch_shuffle"] is False
    # the oracle reads the ground truth, not the sketch: the same episodes, the same metrics; each record names the
    # sketch it was shown, another episode's under the control
    shown = [[r.pop("sketch_sha256") for r in run["episodes"]] for run in (shuffled, normal)]
    assert all(a != b for a, b in zip(*shown))
    assert strip(shuffled["episodes"]) == strip(normal["episodes"])
    assert EvalConfig(agent="x.py:A", split=SPLIT, sketch_shuffle=True).results_path().name == (
        f"A_{SPLIT}_sketch-shuffle.json"
    )


def test_an_agent_is_shown_the_partner_sketch_through_the_runner(tmp_path, episodes):
    path = write_agent(
        tmp_path,
        """
        class Looker:
            name = "looker"
            def reset(self, start):
                self.id = start.episode_id
            def act(self, obs):
                import json, os
                with open(os.environ["LOOKER_LOG"], "a") as f:
                    f.write(json.dumps({"id": self.id, "start": obs["sketch_start"].tolist()}) + "\\n")
                return 0
    """,
    )
    log = tmp_path / "looked.jsonl"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("LOOKER_LOG", str(log))
        evaluate(tmp_path, agent=f"{path}:Looker", episodes=2, sketch_shuffle=True)
    p = sketch_derangement([e.scene_id for e in episodes])
    seen = [json.loads(line) for line in log.read_text().splitlines()]
    seen = [s for s in seen if s["id"] != "warm-up"]  # the warm-up's act on a blank observation
    assert [s["id"] for s in seen] == [episodes[0].episode_id, episodes[1].episode_id]
    for i, s in enumerate(seen):
        assert s["start"] == pytest.approx(episodes[p[i]].info["sketch_start"], abs=1e-6)


def failing_agent(tmp_path) -> str:
    path = write_agent(
        tmp_path,
        """
        class Fails:
            name = "fails"
            def reset(self, start):
                self.index = int(start.episode_id.split("-")[-1])
            def act(self, obs):
                if self.index == 2:
                    raise RuntimeError("boom")
                return 0
    """,
    )
    return f"{path}:Fails"


def partial(tmp_path, agent: str, name: str, **kwargs):
    with pytest.raises(RunError, match="fail-fast"):
        evaluate(tmp_path, name, agent=agent, episodes=4, fail_fast=True, **kwargs)
    return tmp_path / name


def test_resume_never_mixes_shuffled_and_normal_episodes(tmp_path):
    agent = failing_agent(tmp_path)
    normal = partial(tmp_path, agent, "normal.json")
    with pytest.raises(RunError, match="belongs to a different run.*sketch_shuffle: False then, True now"):
        evaluate(tmp_path, "normal.json", agent=agent, episodes=4, resume=True, sketch_shuffle=True)
    partial(tmp_path, agent, "shuffled.json", sketch_shuffle=True)
    with pytest.raises(RunError, match="belongs to a different run.*sketch_shuffle: True then, False now"):
        evaluate(tmp_path, "shuffled.json", agent=agent, episodes=4, resume=True)
    resumed = evaluate(tmp_path, "shuffled.json", agent=agent, episodes=4, resume=True, sketch_shuffle=True)
    assert resumed["run"]["sketch_shuffle"] and [r["index"] for r in resumed["episodes"]] == [0, 1, 2, 3]
    # a sidecar written before the option existed holds normal episodes, and resumes as such
    side = sidecar_path(normal)
    header, records = read_sidecar(side)
    del header["header"]["sketch_shuffle"]
    side.unlink()
    for item in (header, *records):
        append_line(side, item)
    resumed = evaluate(tmp_path, "normal.json", agent=agent, episodes=4, resume=True)
    assert resumed["run"]["sketch_shuffle"] is False and len(resumed["episodes"]) == 4


# --- the leaderboard -------------------------------------------------------------------------------


def shuffled(run: dict) -> dict:
    """``run`` as its sketch-shuffle control: each record shown the sketch the control shows it (``sketch_sha256``,
    which the leaderboard checks), the run marked a control."""
    dataset = Dataset()
    episodes = dataset.split(SPLIT).episodes
    shown = sketch_derangement([e.scene_id for e in episodes])
    sketch = [dataset.manifest.files[episodes[j].info["sketch_file"]] for j in shown]
    records = [r | {"sketch_sha256": sketch[r["index"]]} for r in run["episodes"]]
    return run | {"run": {**run["run"], "sketch_shuffle": True}, "episodes": records}


def test_the_leaderboard_lists_controls_apart_and_never_ranks_them(tmp_path):
    embedded = Dataset()
    episodes = embedded.split(SPLIT).episodes
    runs, data = tmp_path / "runs", embedded_block(embedded)
    write(runs, "alpha.json", split_run(episodes, 120, dataset=data, end="2026-01-01"))
    write(runs, "beta.json", split_run(episodes, 80, dataset=data, name="beta"))
    # newer and perfect, but a control: neither ranked nor replacing alpha's real result
    write(runs, "alpha_shuffle.json", shuffled(split_run(episodes, 400, dataset=data, end="2026-03-01")))
    write(runs, "beta_shuffle3.json", shuffled(split_run(episodes[:3], 3, dataset=data, name="beta")))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no 'older submission' warning: a control is not a resubmission
        csv_path, md, board = write_leaderboard([runs], tmp_path / "lb")
    ranked = board[board["status"] == "ranked"]
    assert list(ranked["agent"]) == ["alpha", "beta"] and list(ranked["rank"]) == [1, 2]
    assert float(ranked[f"{SPLIT} SR"].iloc[0]) == 30.0 and not ranked["sketch_shuffle"].any()
    controls = board[board["sketch_shuffle"]]
    assert list(controls["agent"] + "/" + controls["status"]) == ["alpha/sketch-shuffle control", "beta/partial"]
    assert all(pd.isna(rank) for rank in controls["rank"])
    assert float(controls[f"{SPLIT} SR"].iloc[0]) == 100.0
    text = md.read_text()
    main_part, control_part = text.split("Sketch-shuffle controls")
    assert "sketch-shuffle" not in main_part and "| 1 | alpha 1 |" in main_part and "| 2 | beta 1 |" in main_part
    # the Markdown escapes the brackets of the [sketch-shuffle] mark, so they show as brackets
    assert "| sketch-shuffle control | alpha 1 \\[sketch-shuffle\\] | 100.0 /" in control_part
    assert "| partial | beta 1 \\[sketch-shuffle\\] |" in control_part and "not ranked" in control_part
    with open(csv_path) as f:
        import csv

        rows = list(csv.DictReader(f))
    assert {(r["agent"], r["rank"], r["sketch_shuffle"]) for r in rows} == {
        ("alpha", "1", "False"), ("beta", "2", "False"), ("alpha", "", "True"), ("beta", "", "True")
    }  # fmt: skip
