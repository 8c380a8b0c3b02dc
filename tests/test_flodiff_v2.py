"""FloDiff on task v2 (the markers only): a tiny ``--task-version 2`` run, its exact resume, the heading-free condition
vector, its agent, probe and export under task v2, and old checkpoints loading as they were trained."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch
from skena_baselines.common import sketch_to_start_frame
from skena_baselines.flodiff.agent import WEIGHTS, FloDiffAgent
from skena_baselines.flodiff.model import VECTOR, VECTOR_NO_HEADING, FloDiffConfig, FloDiffNet, condition_vector
from skena_baselines.flodiff.train import TASK_V2, Windows
from skena_baselines.flodiff.train import main as train_main

from tests.training_fixtures import (
    FLODIFF_TINY,
    collect_v2_demos,
    run_main,
    tiny_run_fixture,  # noqa: F401 (the fixture tiny_run)
    trained_here,
)

V2_CONFIG = FloDiffConfig(**TASK_V2)
"""FloDiff as ``--task-version 2`` builds it."""


@pytest.fixture(scope="module")
def v2_demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three train episodes of demonstrations under task v2 (no heading: NaN in the store)."""
    return collect_v2_demos(tmp_path_factory.mktemp("flodiff-v2-demos") / "demos")


@pytest.fixture(scope="module")
def v2_run(v2_demos: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(the demonstrations, a tiny ``--task-version 2`` run on them: ``FLODIFF_TINY``, six updates)."""
    out = tmp_path_factory.mktemp("flodiff-v2") / "run"
    trained_here(train_main, "--out", str(out), "--demos", str(v2_demos), "--task-version", "2", *FLODIFF_TINY)
    return v2_demos, out


def markers(heading: float | None, rows: int = 2) -> dict[str, torch.Tensor]:
    """A batch's pose and markers, with the start heading ``heading`` (none when None)."""
    batch = {
        "pose": torch.tensor([[1.5, -0.5, 0.3], [0.0, 2.0, -2.0]])[:rows],
        "sketch_start": torch.tensor([[0.3, 0.7], [0.6, 0.4]])[:rows],
        "sketch_goal": torch.tensor([[0.8, 0.2], [0.1, 0.5]])[:rows],
    }
    if heading is not None:
        batch["sketch_heading"] = torch.full((rows, 1), heading)
    return batch


def old_vector(batch: dict[str, torch.Tensor], pose_scale: float) -> torch.Tensor:
    """The pose-and-markers input as FloDiff computed it before ``heading_input`` (the shipped model's)."""
    pose, start, goal = batch["pose"], batch["sketch_start"], batch["sketch_goal"]
    heading = batch["sketch_heading"].reshape(-1)
    axes = sketch_to_start_frame(goal[:, None], start, heading)[:, 0]
    parts = [pose[:, :2] / pose_scale, torch.sin(pose[:, 2:3]), torch.cos(pose[:, 2:3]), start, goal,
             torch.sin(heading)[:, None], torch.cos(heading)[:, None], axes]  # fmt: skip
    return torch.cat(parts, dim=1)


# -- the trainer ----------------------------------------------------------------------------------------------------


def test_a_tiny_task_v2_run_trains_a_model_without_the_heading_input(v2_run):
    demos, out = v2_run
    for name in ("model.pt", "model.json", "log.csv", "curve.png", "checkpoint.pt"):
        assert (out / name).is_file(), name
    saved = torch.load(out / "model.pt", weights_only=True)
    assert saved["config"]["heading_input"] is False and FloDiffConfig(**saved["config"]) == V2_CONFIG
    assert saved["meta"]["task_version"] == "2"
    assert saved["model"]["encoder.vector.0.weight"].shape[1] == VECTOR_NO_HEADING
    with (out / "log.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 6 and all(np.isfinite(float(r["loss"])) for r in rows)
    windows = Windows(str(demos), V2_CONFIG)
    batch = windows.batch(np.arange(4))
    assert "sketch_heading" not in batch and windows.markers.shape[1] == 4 and np.isfinite(windows.markers).all()


def test_a_task_v2_run_killed_and_resumed_ends_with_the_same_weights_and_log(v2_run, tmp_path):
    demos, straight = v2_run
    resumed = tmp_path / "resumed"
    common = ["--out", str(resumed), "--demos", str(demos), "--task-version", "2", *FLODIFF_TINY]
    assert "halted after 4 updates" in trained_here(train_main, *common, "--halt-after-updates", "4")
    assert "resumed" in trained_here(train_main, *common, "--resume")
    a = torch.load(straight / "model.pt", weights_only=True)["model"]
    b = torch.load(resumed / "model.pt", weights_only=True)["model"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)

    def without_wall(path: Path) -> list[list[str]]:
        return [r.split(",")[:2] + r.split(",")[3:] for r in path.read_text().splitlines()]

    assert without_wall(straight / "log.csv") == without_wall(resumed / "log.csv")


def test_demonstrations_of_the_other_task_and_an_unknown_task_version_are_refused(tiny_run, v2_demos, tmp_path):
    v1_into_v2 = run_main(train_main, "--out", str(tmp_path / "a"), "--demos", str(tiny_run.demos),
                          "--task-version", "2", *FLODIFF_TINY)  # fmt: skip
    assert v1_into_v2.code == 2
    assert "collected under task v1 (the start heading); the model is trained for task v2" in v1_into_v2.err
    assert "--task-version 2" in v1_into_v2.err
    v2_into_v1 = run_main(train_main, "--out", str(tmp_path / "b"), "--demos", str(v2_demos), *FLODIFF_TINY)
    assert v2_into_v1.code == 2 and "collected under task v2" in v2_into_v1.err
    unknown = run_main(train_main, "--out", str(tmp_path / "c"), "--demos", str(v2_demos), "--task-version", "3")
    assert unknown.code == 2 and "--task-version 3" in unknown.err and "give 1 or 2" in unknown.err
    assert not (tmp_path / "c").exists()  # refused before anything was written


# -- the network ----------------------------------------------------------------------------------------------------


def test_the_v2_condition_vector_does_not_depend_on_the_heading():
    torch.manual_seed(0)
    net = FloDiffNet(V2_CONFIG).eval()
    assert net.encoder.vector[0].in_features == VECTOR_NO_HEADING
    vectors = [net._vector(markers(h)) for h in (None, 0.4, 2.5, float("nan"))]
    assert all(torch.equal(v, vectors[0]) for v in vectors[1:])
    batch = markers(None)
    offset = batch["sketch_goal"] - batch["sketch_start"]  # in the sketch's image axes, turned by no heading
    pose = batch["pose"]
    expected = torch.cat([pose[:, :2] / V2_CONFIG.pose_scale, torch.sin(pose[:, 2:3]), torch.cos(pose[:, 2:3]),
                          batch["sketch_start"], batch["sketch_goal"], offset, offset.norm(dim=1, keepdim=True)],
                         dim=1)  # fmt: skip
    assert torch.allclose(vectors[0], expected, atol=1e-7)
    assert torch.equal(condition_vector(*batch.values(), None, V2_CONFIG.pose_scale), vectors[0])
    g = torch.Generator().manual_seed(1)
    frames = {"depth": torch.rand(2, V2_CONFIG.context + 1, 64, 64, generator=g) * 5,
              "sketch": (torch.rand(2, 3, 128, 128, generator=g) * 255).to(torch.uint8)}  # fmt: skip
    with torch.no_grad():
        conditions = [net.condition({**frames, **markers(h)}) for h in (None, 0.4, 2.5)]
    assert all(torch.equal(c, conditions[0]) for c in conditions[1:])


def test_a_v1_model_still_reads_the_heading_and_refuses_a_batch_without_it():
    torch.manual_seed(0)
    net = FloDiffNet(FloDiffConfig()).eval()
    assert net.encoder.vector[0].in_features == VECTOR
    a, b = net._vector(markers(0.4)), net._vector(markers(2.5))
    assert not torch.equal(a, b)
    assert torch.equal(a, old_vector(markers(0.4), FloDiffConfig().pose_scale))  # bit for bit as before
    with pytest.raises(ValueError, match="no sketch_heading: play it under --task-version 1"):
        net._vector(markers(None))


def test_a_config_without_heading_input_loads_as_the_heading_reading_model():
    saved = torch.load(WEIGHTS / "flodiff.pt", weights_only=True)
    assert "heading_input" not in saved["config"]  # the shipped weights predate the option
    old = {k: v for k, v in FloDiffConfig().to_dict().items() if k != "heading_input"}
    assert FloDiffConfig(**old).heading_input and FloDiffConfig(**saved["config"]).heading_input
    agent = FloDiffAgent()
    assert agent.config.heading_input and agent.task_versions == FloDiffAgent.task_versions == ("1",)
    assert saved["model"]["encoder.vector.0.weight"].shape[1] == VECTOR


# -- the agent, the probe and the export ----------------------------------------------------------------------------


def test_the_task_v2_agent_plays_an_episode_through_the_runner_under_task_v2(v2_run, tmp_path):
    from tests.conftest import evaluate

    _, out = v2_run
    agent = FloDiffAgent(checkpoint=str(out / "model.pt"))
    assert agent.task_versions == ("2",) and FloDiffAgent.task_versions == ("1",)
    results = evaluate(tmp_path, agent="flodiff", checkpoint=str(out / "model.pt"), episodes=1, renderer="fast",
                       resolution=None)  # fmt: skip
    [record] = results["episodes"]
    assert record["error"] is None and record["steps"] >= 1  # reading sketch_heading would have failed the episode
    assert results["task"]["version"] == "2"


def test_the_probe_and_the_export_take_a_task_v2_checkpoint(v2_run, tmp_path, monkeypatch, capsys):
    """The probe plays train episodes under the checkpoint's task version (no ``sketch_heading`` in what the agent
    sees); the export ships it float16, its config and task version kept, and the agent plays it under task v2."""
    from skena_baselines.flodiff.export import export
    from skena_baselines.flodiff.probe import main as probe_main

    _, run = v2_run
    seen: list[bool] = []
    act = FloDiffAgent.act

    def watched(self, observation):
        seen.append("sketch_heading" in observation)
        return act(self, observation)

    monkeypatch.setattr(FloDiffAgent, "act", watched)
    assert probe_main([str(run / "model.pt"), "--stop-distance", "1000", "--episodes", "1"]) == 0
    assert seen == [False] and "stopped 1.000" in capsys.readouterr().out  # STOP at the first step
    out = export(run, stop_distance=0.75, replan_every=4, weights=tmp_path / "weights")
    shipped = torch.load(out, weights_only=True)
    assert shipped["config"]["heading_input"] is False and shipped["meta"]["task_version"] == "2"
    assert all(v.dtype == torch.float16 for v in shipped["model"].values() if v.is_floating_point())
    agent = FloDiffAgent(checkpoint=str(out))
    assert agent.task_versions == ("2",) and agent.stop_distance == 0.75
