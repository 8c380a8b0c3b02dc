"""Task v2, the paper's: the sketch shows the start and goal markers only and no heading is given; task v1 (the
heading given) stays selectable, and a dataset made for one task is never silently played as the other."""

from __future__ import annotations

import json

import gymnasium
import numpy as np
import pytest

import skena_bench
from skena_bench.config import TASK_VERSION, TaskConfig
from skena_bench.env import SkeNaEnv
from skena_bench.env_spec import EnvSpec, dataset_task_version
from skena_bench.errors import InvalidArgument
from skena_bench.sketch.markers import START_COLOR


def start_colour_outside_disc(obs: dict) -> int:
    """Pixels of the start marker's colour farther from its centre than its disc: the heading arrow's."""
    image = obs["sketch"].astype(np.int32)
    size = image.shape[0]
    near = np.abs(image - np.array(START_COLOR)).sum(axis=2) < 60
    yy, xx = np.mgrid[0:size, 0:size]
    cx, cy = obs["sketch_start"] * size
    outside = (xx - cx) ** 2 + (yy - cy) ** 2 > (0.022 * size + 2) ** 2
    return int((near & outside).sum())


def test_the_default_task_is_v2_and_an_unknown_version_is_refused():
    assert TASK_VERSION == "2" and TaskConfig().version == "2" and not TaskConfig().heading_given
    assert TaskConfig(version="1").heading_given
    with pytest.raises(InvalidArgument, match="task version '3'"):
        TaskConfig(version="3")
    with pytest.raises(InvalidArgument, match="task_version='7'; choose '1' or '2'"):
        EnvSpec(task_version="7")


@pytest.mark.parametrize("version", ["1", "2"])
def test_each_task_version_has_its_env_id_observation_and_drawing(version):
    env = gymnasium.make(skena_bench.ENV_IDS[version], resolution=32, renderer="fast").unwrapped
    obs, _ = env.reset(seed=3)
    assert env.task.version == version
    assert ("sketch_heading" in obs) == (version == "1")
    assert set(obs) == set(env.observation_space.spaces)
    arrow = start_colour_outside_disc(obs)
    assert (arrow > 0) if version == "1" else (arrow == 0)
    obs, *_ = env.step(1)
    assert ("sketch_heading" in obs) == (version == "1")
    env.close()


def test_the_default_env_id_is_the_papers_task():
    assert skena_bench.ENV_ID == "skena/SkeNa-v2"


def test_a_task_v1_dataset_plays_task_v1_unless_told_otherwise_and_refuses_v2():
    # the embedded sor-procedural-v2 draws the heading arrow on every sketch: a task v1 dataset, reached by its name
    assert dataset_task_version("sor-procedural-v2") == "1" and dataset_task_version(None) == "2"
    env = SkeNaEnv(split="val_seen_low", data="sor-procedural-v2", renderer="fast", resolution=32)
    obs, _ = env.reset()
    assert env.task.version == "1" and "sketch_heading" in obs
    env.close()
    with pytest.raises(InvalidArgument, match="task v1 dataset.*--task-version 1"):
        SkeNaEnv(split="val_seen_low", data="sor-procedural-v2", renderer="fast", resolution=32, task_version="2")


def test_the_embedded_default_plays_the_papers_task_and_draws_the_arrow_for_task_v1():
    env = SkeNaEnv(split="val_unseen_high", renderer="fast", resolution=32)
    obs, _ = env.reset()
    assert env.task.version == "2" and "sketch_heading" not in obs and start_colour_outside_disc(obs) == 0
    env.close()
    env = SkeNaEnv(split="val_unseen_high", renderer="fast", resolution=32, task_version="1")
    obs, _ = env.reset()
    assert env.task.version == "1" and "sketch_heading" in obs and start_colour_outside_disc(obs) > 0
    env.close()


def test_the_learned_agents_declare_task_v1_and_the_sb3_extractor_reads_either():
    import torch
    from skena_baselines.flodiff.agent import FloDiffAgent
    from skena_baselines.skenavigator.agent import SkeNavigatorAgent
    from skena_baselines.sketchnav.agent import SketchNavAgent

    from skena_bench.env import observation_space
    from skena_bench.sb3 import SkeNaExtractor

    assert SkeNavigatorAgent.task_versions == FloDiffAgent.task_versions == ("1",)
    assert not hasattr(SketchNavAgent, "task_versions")  # it plays both: it searches the rotation without one
    sizes = {}
    for version in ("1", "2"):
        space = observation_space(TaskConfig(version=version).with_resolution(40))
        extractor = SkeNaExtractor(space, image_size=40, cnn_features=8)
        batch = {k: torch.as_tensor(np.stack([s.sample(), s.sample()])).float() for k, s in space.spaces.items()}
        sizes[version] = extractor(batch).shape[1]
    assert sizes["1"] == sizes["2"] + 2  # sin and cos of the heading


def test_a_v2_dataset_file_is_ranked_on_its_own_table_and_a_relabelled_one_is_refused(tmp_path):
    """Results on sor-procedural-v2 and on v3 are never mixed: each is ranked on the table of its task version and
    dataset; a v2 file whose dataset block claims v3 is refused, saying whose hash it carries."""
    import copy

    from skena_bench.dataset.store import Dataset
    from skena_bench.eval.leaderboard import write_leaderboard
    from tests.conftest import write
    from tests.test_results import SPLIT, embedded_block, played, results_file

    runs = tmp_path / "runs"
    for data in ("sor-procedural-v3", "sor-procedural-v2"):
        dataset = Dataset(data)
        records = [
            played(i, e, "success" if i % 2 else "lost", data) for i, e in enumerate(dataset.split(SPLIT).episodes)
        ]
        write(runs, f"{data}.json", results_file(records, embedded_block(dataset)))
        if data == "sor-procedural-v2":
            relabelled = copy.deepcopy(results_file(records, embedded_block(dataset), name="beta"))
            relabelled["dataset"]["version"] = "sor-procedural-v3"
            write(runs, "relabelled.json", relabelled)
    with pytest.warns(UserWarning, match="relabelled.json: its dataset hash is sor-procedural-v2's, but it names "
                                         "sor-procedural-v3"):  # fmt: skip
        _, md, board = write_leaderboard([runs], tmp_path / "lb")
    ranked = board[board["status"] == "ranked"]
    assert sorted(ranked["dataset_version"]) == ["sor-procedural-v2", "sor-procedural-v3"]
    assert list(ranked["rank"]) == [1, 1]  # one table each
    assert "beta" not in set(board["agent"])
    text = md.read_text()
    assert text.index("### task v1, sor-procedural-v3") < text.index("### task v1, sor-procedural-v2")


def test_an_agent_of_task_v1_only_plays_task_v1_unless_told_otherwise(tmp_path, capsys):
    """``skena-bench eval --agent skenavigator`` on the default (task v2) dataset plays the agent's task, v1, and
    says so; ``--task-version 2`` given explicitly is refused with what to do."""
    from skena_bench.errors import RunError
    from skena_bench.eval.runner import EvalConfig, run_eval
    from tests.conftest import write_agent

    path = write_agent(
        tmp_path,
        """
        class HeadingReader:
            name = "heading-reader"
            task_versions = ("1",)

            def reset(self, start):
                self.version = start.task.version

            def act(self, observation):
                assert self.version == "1" and "sketch_heading" in observation
                return 0
    """,
    )
    settings = {"agent": f"{path}:HeadingReader", "split": "val_unseen_high", "episodes": 2, "resolution": 32,
                "workers": 1, "renderer": "fast"}  # fmt: skip
    results = run_eval(EvalConfig(**settings, out=str(tmp_path / "r.json")), progress=True)[0]
    assert results["task"]["version"] == "1" and results["dataset"]["version"] == "sor-procedural-v3"
    assert all(r["error"] is None for r in results["episodes"])
    assert "plays task v1 only, so this run plays task v1 (the heading arrow drawn" in capsys.readouterr().err
    with pytest.raises(RunError, match="plays task v1 only, and this run is task v2.*--task-version 1"):
        run_eval(EvalConfig(**settings, out=str(tmp_path / "r2.json"), task_version="2"), progress=False)


def test_eval_on_the_v2_dataset_plays_task_v1_and_says_so(tmp_path, capsys):
    """``--data sor-procedural-v2`` (an older dataset, its sketches with the arrow) still evaluates, under task v1,
    and the runner says why; the results name that dataset and task, so they rank on their own table."""
    from skena_bench.cli import main

    out = tmp_path / "v2.json"
    argv = ["eval", "--agent", "random", "--split", "val_seen_low", "--data", "sor-procedural-v2", "--episodes", "2",
            "--resolution", "32", "--renderer", "fast", "--workers", "1", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    assert "sor-procedural-v2 is a task v1 dataset, so this run plays task v1" in capsys.readouterr().err
    data = json.loads(out.read_text())
    assert data["task"]["version"] == "1" and data["dataset"]["version"] == "sor-procedural-v2"


def test_reproduce_replays_each_row_on_its_own_dataset(monkeypatch):
    """Rows on the default dataset and on sor-procedural-v2 side by side: each replay is given its row's --data
    (None for the default; pandas turns that None into NaN once a name is in the column)."""
    import pandas as pd

    from skena_bench.eval import leaderboard

    # runs_table's data column: NaN for the default dataset beside a name (what broke `--reproduce` once)
    runs = pd.DataFrame({"used": [True, True], "status": [leaderboard.RANKED] * 2, "results": [{"a": 1}, {"b": 2}],
                         "data": [float("nan"), "sor-procedural-v2"]})  # fmt: skip
    given = []
    monkeypatch.setattr(leaderboard, "reproduce_run", lambda r, k, data, timeout: given.append(data) or "verified")
    assert list(leaderboard.reproduce_rows(runs, 2)) == ["verified", "verified"]
    assert given == [None, "sor-procedural-v2"]
