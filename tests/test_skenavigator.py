"""SkeNavigator: RMD on hand-built maps, DAGP and the GRU's contracts, the trainer's exact resume, the agent plugin."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from skena_baselines.skenavigator.agent import WEIGHTS, CheckpointError, SkeNavigatorAgent
from skena_baselines.skenavigator.model import ModelConfig, SkeNavigatorNet, sketch_to_start_frame
from skena_baselines.skenavigator.rmd import lattice, ray_descriptors, sketch_obstacles
from skena_baselines.skenavigator.train import main as train_main

from tests.training_fixtures import SKENAVIGATOR_TINY, run_main, tiny_run_fixture  # noqa: F401 (the fixture tiny_run)

CENTRE = 4 * 9 + 4  # the middle keypoint of the 9 x 9 lattice, at (0.5, 0.5)
EAST, NORTH, WEST, SOUTH = 0, 2, 4, 6  # ray k leaves at 2 pi k / 8, counter-clockwise as displayed


# -- RMD ------------------------------------------------------------------------------------------------------------


def test_lattice_is_row_major_cell_centres():
    points = lattice(9, 9)
    assert points.shape == (81, 2)
    assert torch.allclose(points[0], torch.tensor([0.5 / 9, 0.5 / 9]))
    assert torch.allclose(points[1], torch.tensor([1.5 / 9, 0.5 / 9]))  # x grows first
    assert torch.allclose(points[CENTRE], torch.tensor([0.5, 0.5]))


def test_rays_measure_the_distance_to_a_wall_and_to_the_border():
    size = 90
    grid = torch.zeros(1, size, size, dtype=torch.bool)
    grid[0, :, 60] = True  # a wall 15 cells right of the centre keypoint (column 45)
    grid[0, 70:, :] = True  # a floor-wide block from row 70 down: 25 cells below the centre
    rmd = ray_descriptors(grid, rays=8, max_range=0.5)
    assert rmd.shape == (1, 81, 10)
    centre = rmd[0, CENTRE]
    step = (1 / size) / 0.5  # one marching step, as a fraction of the range
    assert centre[EAST].item() == pytest.approx(15 / 45, abs=step)
    assert centre[SOUTH].item() == pytest.approx(25 / 45, abs=step)
    assert centre[WEST].item() == 1.0  # the border is 45 cells away: just inside the range
    assert centre[NORTH].item() == 1.0
    diagonal = centre[1].item()  # north-east: meets the wall after 15 cells of x, i.e. 15 * sqrt(2) cells
    assert diagonal == pytest.approx(15 * math.sqrt(2) / 45, abs=2 * step)
    assert torch.allclose(centre[8:], torch.tensor([0.5, 0.5]))


def test_a_keypoint_on_an_obstacle_reads_zero_and_the_batch_is_independent():
    free = torch.zeros(32, 32, dtype=torch.bool)
    full = torch.ones(32, 32, dtype=torch.bool)
    rmd = ray_descriptors(torch.stack([free, full]))
    assert torch.all(rmd[1, :, :8] == 0)
    alone = ray_descriptors(free[None])
    assert torch.equal(rmd[0], alone[0])
    # a free map: every ray ends at the border or at its range, so the descriptors are in (0, 1]
    assert torch.all(rmd[0, :, :8] > 0) and torch.all(rmd[0, :, :8] <= 1)


def test_rmd_refuses_a_map_without_a_batch_dimension():
    with pytest.raises(ValueError, match=r"\(B, H, W\)"):
        ray_descriptors(torch.zeros(32, 32))


def test_sketch_obstacles_are_the_dark_ink_not_the_markers():
    sketch = np.full((3, 64, 64), 255, np.uint8)
    sketch[:, 10, :] = 30  # a pen stroke
    sketch[:, 40:44, 40:44] = np.array([40, 90, 230], np.uint8)[:, None, None]  # the blue start marker
    sketch[:, 50:54, 20:24] = np.array([150, 40, 190], np.uint8)[:, None, None]  # the purple goal marker
    ink = sketch_obstacles(torch.from_numpy(sketch)[None], dilate=0)[0]
    assert ink[10].all() and int(ink.sum()) == 64


def test_the_sketch_goal_ahead_of_the_start_arrow_is_straight_ahead_in_the_start_frame():
    start = torch.tensor([[0.5, 0.5]])
    up = torch.tensor([math.pi / 2])  # the start arrow points up the page
    ahead = sketch_to_start_frame(torch.tensor([[[0.5, 0.2]]]), start, up)[0, 0]
    left = sketch_to_start_frame(torch.tensor([[[0.3, 0.5]]]), start, up)[0, 0]
    assert torch.allclose(ahead, torch.tensor([0.3, 0.0]), atol=1e-6)
    assert torch.allclose(left, torch.tensor([0.0, 0.2]), atol=1e-6)


# -- the network ------------------------------------------------------------------------------------------------------


def episode_obs(config: ModelConfig, steps: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "depth": torch.rand(steps, 1, config.resolution, config.resolution, generator=g) * 5,
        "map": torch.rand(steps, 2, config.map_size, config.map_size, generator=g) > 0.8,
        "pose": torch.rand(steps, 3, generator=g),
    }


def sketch_obs(config: ModelConfig, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "sketch": (torch.rand(1, 3, config.sketch_size, config.sketch_size, generator=g) * 255).to(torch.uint8),
        "sketch_start": torch.tensor([[0.3, 0.7]]),
        "sketch_goal": torch.tensor([[0.8, 0.2]]),
        "sketch_heading": torch.tensor([[0.4]]),
    }


def test_dagp_predicts_a_weighted_mean_of_the_maps_keypoints():
    torch.manual_seed(0)
    config = ModelConfig()
    net = SkeNavigatorNet(config).eval()
    with torch.no_grad():
        code = net.encode_sketch(sketch_obs(config))
        obs = episode_obs(config, 5)
        tokens = code["tokens"].expand(5, -1, -1)
        goal, weights = net.dagp(obs["map"][:, 0], tokens, code["markers"][:, 6:9].expand(5, -1))
    assert weights.shape == (5, 81)
    assert torch.allclose(weights.sum(1), torch.ones(5))
    reach = config.map_size * config.map_cell / 2
    assert torch.all(goal.abs() <= reach)
    assert torch.allclose(goal, weights @ net.dagp.map_keypoints_m)


def test_the_gru_state_is_zeroed_where_an_episode_starts():
    torch.manual_seed(0)
    config = ModelConfig(use_map=False, use_dagp=False)
    net = SkeNavigatorNet(config).eval()
    with torch.no_grad():
        x = torch.randn(6, 1, net.gru.input_size)
        starts = torch.zeros(6, 1)
        starts[3] = 1.0  # a new episode at step 3
        carried, _, _ = net.recurrent(x, torch.randn(1, 1, config.hidden), starts)
        fresh, _, _ = net.recurrent(x[3:], net.initial_state(1), torch.tensor([[1.0], [0.0], [0.0]]))
    assert torch.allclose(carried[3:], fresh, atol=1e-6)


def test_a_model_config_refuses_dagp_without_the_map():
    with pytest.raises(ValueError, match="use_dagp needs use_map"):
        ModelConfig(use_map=False, use_dagp=True)


# -- the trainer ----------------------------------------------------------------------------------------------------


def test_a_tiny_run_writes_the_model_its_log_and_its_curve(tiny_run):
    straight = tiny_run.skenavigator.straight
    for name in ("model.pt", "model.json", "log.csv", "curve.png", "checkpoint.pt"):
        assert (straight / name).is_file(), name
    phases = [line.split(",")[0] for line in (straight / "log.csv").read_text().splitlines()[1:]]
    assert phases == ["bc", "bc", "dagger", "ppo", "ppo"]


def test_a_run_killed_in_every_phase_and_resumed_ends_with_the_same_weights(tiny_run):
    straight, resumed = tiny_run.skenavigator.straight, tiny_run.skenavigator.resumed
    a = torch.load(straight / "model.pt", weights_only=True)["model"]
    b = torch.load(resumed / "model.pt", weights_only=True)["model"]
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    drop_wall = [",".join(r.split(",")[:4] + r.split(",")[5:]) for r in (straight / "log.csv").read_text().splitlines()]
    again = [",".join(r.split(",")[:4] + r.split(",")[5:]) for r in (resumed / "log.csv").read_text().splitlines()]
    assert drop_wall == again


def test_the_trainer_refuses_to_overwrite_a_run_and_a_resume_with_other_settings(tiny_run):
    straight = tiny_run.skenavigator.straight
    log = (straight / "log.csv").read_bytes()
    common = ["--out", str(straight), "--demos", str(tiny_run.demos)]
    again = run_main(train_main, *common, *SKENAVIGATOR_TINY)
    assert again.code == 2 and "already holds a run" in again.err
    other = run_main(train_main, *common, *SKENAVIGATOR_TINY[:-2], "--critic-warmup", "2", "--resume")
    assert other.code == 2 and "critic_warmup" in other.err
    assert (straight / "log.csv").read_bytes() == log  # neither touched the run


def test_the_trainer_names_demonstrations_of_the_wrong_size(tiny_run, tmp_path):
    run = run_main(
        train_main, "--out", str(tmp_path / "run"), "--demos", str(tiny_run.small_demos), "--bc-updates", "1"
    )
    assert run.code == 2 and "--resolution 64 --sketch-size 128" in run.err


def test_the_trainer_refuses_demonstrations_of_the_other_task_version(tiny_run, tmp_path):
    """A task-v1 run (today's models read the start heading) refuses demonstrations collected under task v2 (no
    heading), and a task-v2 run those of task v1, each with the command that collects fitting ones."""
    run = run_main(train_main, "--out", str(tmp_path / "run"), "--demos", str(tiny_run.v2_demos), "--bc-updates", "1")
    assert run.code == 2 and "collected under task v2" in run.err and "--task-version 1" in run.err
    run = run_main(train_main, "--out", str(tmp_path / "run2"), "--task-version", "2", "--demos", str(tiny_run.demos),
                   "--bc-updates", "1")  # fmt: skip
    assert run.code == 2 and "collected under task v1" in run.err and "--task-version 2" in run.err


# -- the agent ------------------------------------------------------------------------------------------------------


def test_the_agent_plays_a_trained_checkpoint_through_the_runner(tiny_run, tmp_path):
    from tests.conftest import evaluate

    straight = tiny_run.skenavigator.straight
    results = evaluate(tmp_path, agent="skenavigator", checkpoint=str(straight / "model.pt"), episodes=1,
                       renderer="fast", resolution=None)  # fmt: skip
    [record] = results["episodes"]
    assert record["error"] is None and record["steps"] >= 1
    assert results["agent"]["checkpoint_sha256"] is not None
    again = evaluate(tmp_path, name="again.json", agent="skenavigator", checkpoint=str(straight / "model.pt"),
                     episodes=1, renderer="fast", resolution=None)  # fmt: skip
    assert again["episodes"][0]["steps"] == record["steps"]  # the policy samples from a per-episode seed


def test_an_exported_checkpoint_is_float16_for_its_agent_only(tiny_run, tmp_path):
    from skena_baselines.skenavigator.export import export

    from tests.conftest import evaluate

    straight = tiny_run.skenavigator.straight
    out = export(straight, "skenavigator", stop_threshold=0.3, weights=tmp_path / "weights")
    shipped = torch.load(out, weights_only=True)
    assert all(v.dtype == torch.float16 for v in shipped["model"].values() if v.is_floating_point())
    assert shipped["meta"]["stop_threshold"] == 0.3 and (tmp_path / "weights" / "skenavigator_curve.png").is_file()
    results = evaluate(tmp_path, agent="skenavigator", checkpoint=str(out), episodes=1, renderer="fast",
                       resolution=None)  # fmt: skip
    assert results["episodes"][0]["error"] is None
    with pytest.raises(SystemExit, match="trained variant 'full'; the agent 'skenavigator-depth' plays 'depth'"):
        export(straight, "skenavigator-depth", weights=tmp_path / "other")


def test_an_agent_refuses_a_checkpoint_of_another_variant_or_no_checkpoint(tiny_run, tmp_path):
    from skena_baselines.skenavigator.agent import SkeNavigatorDepthAgent

    straight = tiny_run.skenavigator.straight
    with pytest.raises(CheckpointError, match="holds a 'full' model"):
        SkeNavigatorDepthAgent(checkpoint=str(straight / "model.pt"))
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="is not a SkeNavigator checkpoint"):
        SkeNavigatorAgent(checkpoint=str(broken))
    with pytest.raises(CheckpointError, match="train one with"):
        SkeNavigatorAgent(checkpoint=str(tmp_path / "missing.pt"))


def test_the_shipped_checkpoint_loads_with_its_model_card():
    path = WEIGHTS / "skenavigator.pt"
    assert path.is_file(), "the package ships SkeNavigator's weights"
    assert path.stat().st_size < 40e6
    assert (WEIGHTS / "skenavigator.md").is_file()
    agent = SkeNavigatorAgent()
    assert agent.checkpoint == str(path) and agent.resolution == 64 and agent.sketch_size == 128
