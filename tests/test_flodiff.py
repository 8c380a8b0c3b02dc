"""FloDiff: the training windows, the U-Net and the sampler, the controller, the trainer's exact resume, the plugin."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from skena_baselines.flodiff.agent import (
    FORWARD,
    LEFT,
    RIGHT,
    STOP,
    WEIGHTS,
    CheckpointError,
    FloDiffAgent,
    controller_action,
    to_agent_frame,
    to_start_frame,
)
from skena_baselines.flodiff.model import FloDiffConfig, FloDiffNet, scheduler
from skena_baselines.flodiff.train import Windows
from skena_baselines.flodiff.train import main as train_main

from skena_bench.errors import InvalidArgument
from tests.training_fixtures import FLODIFF_TINY, run_main, tiny_run_fixture  # noqa: F401 (the fixture tiny_run)

# -- geometry and the controller ------------------------------------------------------------------------------------


def test_the_start_and_agent_frames_are_inverse_and_the_agent_frame_looks_along_the_heading():
    pose = np.array([2.0, -1.0, math.pi / 2])  # at (2, -1), facing the start frame's +y
    ahead = to_start_frame(np.array([[1.0, 0.0]]), pose)
    assert np.allclose(ahead, [[2.0, 0.0]])  # one metre ahead is one metre further along +y
    points = np.array([[0.3, 4.0], [-2.0, 1.5]])
    assert np.allclose(to_agent_frame(to_start_frame(points, pose), pose), points)


@pytest.mark.parametrize(
    ("target", "action"),
    [((1.0, 0.0), FORWARD), ((1.0, 0.2), FORWARD), ((1.0, 1.0), LEFT), ((1.0, -1.0), RIGHT), ((-1.0, 0.01), LEFT)],
)
def test_the_controller_turns_toward_a_waypoint_more_than_half_a_turn_off_and_steps_otherwise(target, action):
    assert controller_action(np.array(target), math.radians(30)) == action


# -- the networks and the sampler -----------------------------------------------------------------------------------


def test_a_horizon_the_unet_cannot_halve_is_refused():
    with pytest.raises(InvalidArgument, match="divisible"):
        FloDiffConfig(horizon=7)


def test_the_condition_steers_the_noise_prediction_and_sampling_is_seeded_and_clipped():
    torch.manual_seed(0)
    config = FloDiffConfig()
    net = FloDiffNet(config).eval()
    x, steps = torch.randn(2, config.horizon, 2), torch.tensor([3, 3])
    cond = torch.randn(1, config.token_dim).expand(2, -1).clone()
    same = net.noise(x, steps, cond)
    assert same.shape == (2, config.horizon, 2)
    assert torch.allclose(same[0], net.noise(x[:1], steps[:1], cond[:1])[0], atol=1e-6)  # batch-independent
    cond[1] += 1.0
    assert not torch.allclose(net.noise(x, steps, cond)[1], same[1])  # FiLM: another condition, another output
    noise_scheduler = scheduler(config)
    a = net.sample(cond, noise_scheduler, torch.Generator().manual_seed(7))
    b = net.sample(cond, noise_scheduler, torch.Generator().manual_seed(7))
    c = net.sample(cond, noise_scheduler, torch.Generator().manual_seed(8))
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert a.abs().max() <= config.waypoint_scale + 1e-6  # clipped samples, in metres


def test_the_split_film_sampler_computes_the_trained_networks_function():
    """The agent's U-Net path (FiLM's condition part once per plan, the step's part kept, convolutions in oneDNN:
    ``make_rowwise``) is the trained ``forward`` rounded in another order: equal to 1e-5, and its samples the ones
    the network with its plain layers draws from the same noise, to 1e-4 m."""
    torch.manual_seed(0)
    config = FloDiffConfig()
    net = FloDiffNet(config).eval()
    x, cond = torch.randn(5, config.horizon, 2), torch.randn(5, config.token_dim)
    with torch.inference_mode():
        films = [c + s for c, s in zip(net.noise.condition_films(cond), net.noise.step_films(4, config.token_dim))]
        expected = net.noise(x, torch.full((5,), 4), cond)
        assert torch.allclose(net.noise.denoise(x, tuple(films)), expected, atol=1e-5)
        noise_scheduler = scheduler(config)
        reference = net.sample(cond, noise_scheduler, torch.Generator().manual_seed(3))
        fast = FloDiffNet(config)
        fast.load_state_dict(net.state_dict())
        fast = fast.eval().make_rowwise()
        kept: dict[int, list] = {}
        got = fast.sample(cond, noise_scheduler, torch.Generator().manual_seed(3), step_films=kept)
        assert torch.allclose(got, reference, atol=1e-4)
        assert sorted(kept) == sorted(int(t) for t in noise_scheduler.timesteps)  # a step part per diffusion step


# -- the training windows -------------------------------------------------------------------------------------------


def test_windows_hold_the_past_frames_and_the_experts_next_waypoints_in_the_agents_frame(tiny_run):
    config = FloDiffConfig()
    windows = Windows(str(tiny_run.demos), config)
    lo, hi = int(windows.offsets[1]), int(windows.offsets[2]) - 1  # the second episode
    first = windows.batch(np.array([lo]))
    assert torch.equal(first["depth"][0, 0], first["depth"][0, -1])  # no past at step 0: the frame repeats
    middle = lo + 3
    b = windows.batch(np.array([middle]))
    assert np.allclose(b["depth"][0, 0].numpy(), windows.depth_mm[middle - 3] / 1000.0)
    pose = windows.pose[middle]
    for k in range(config.horizon):
        later = min(middle + config.waypoint_stride * (k + 1), hi)
        expected = to_agent_frame(windows.pose[later : later + 1, :2].astype(np.float64), pose.astype(np.float64))
        assert np.allclose(b["waypoints"][0, k].numpy() * config.waypoint_scale, expected[0], atol=1e-5)
    end = windows.batch(np.array([hi]))
    assert torch.allclose(end["waypoints"], torch.zeros_like(end["waypoints"]), atol=1e-6)  # the path has ended
    assert float(b["distance"][0]) == pytest.approx(float(windows.distance[middle]))
    assert torch.equal(b["sketch"][0], torch.from_numpy(windows.sketch[1]))


def test_windows_refuse_demonstrations_of_another_size(tiny_run):
    with pytest.raises(Exception, match="--resolution 64 --sketch-size 128"):
        Windows(str(tiny_run.small_demos), FloDiffConfig())


# -- the trainer ----------------------------------------------------------------------------------------------------


def test_a_run_killed_and_resumed_ends_with_the_same_weights_and_log(tiny_run):
    straight, resumed = tiny_run.flodiff.straight, tiny_run.flodiff.resumed
    for name in ("model.pt", "model.json", "log.csv", "curve.png", "checkpoint.pt"):
        assert (straight / name).is_file(), name
    a = torch.load(straight / "model.pt", weights_only=True)["model"]
    b = torch.load(resumed / "model.pt", weights_only=True)["model"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)

    def without_wall(path: Path) -> list[list[str]]:
        return [r.split(",")[:2] + r.split(",")[3:] for r in path.read_text().splitlines()]

    rows = without_wall(straight / "log.csv")
    assert len(rows) == 1 + 6 and rows == without_wall(resumed / "log.csv")
    assert rows[3][-2] != ""  # the held-out losses at every --eval-every updates


def test_the_trainer_refuses_to_overwrite_a_run_and_a_resume_with_other_settings(tiny_run):
    straight = tiny_run.flodiff.straight
    log = (straight / "log.csv").read_bytes()
    common = ["--out", str(straight), "--demos", str(tiny_run.demos), *FLODIFF_TINY]
    again = run_main(train_main, *common)
    assert again.code == 2 and "already holds a run" in again.err
    other = run_main(train_main, *common, "--alpha", "0.5", "--resume")
    assert other.code == 2 and "alpha" in other.err
    assert (straight / "log.csv").read_bytes() == log  # neither touched the run


# -- the agent ------------------------------------------------------------------------------------------------------


def test_the_agent_plays_a_trained_checkpoint_through_the_runner(tiny_run, tmp_path):
    from tests.conftest import evaluate

    straight = tiny_run.flodiff.straight
    kwargs = {"agent": "flodiff", "checkpoint": str(straight / "model.pt"), "episodes": 1, "renderer": "fast",
              "resolution": None, "record": str(tmp_path / "rec")}  # fmt: skip
    results = evaluate(tmp_path, **kwargs)
    [record] = results["episodes"]
    assert record["error"] is None and record["steps"] >= 1
    again = evaluate(tmp_path, name="again.json", **{**kwargs, "record": None})
    assert again["episodes"][0]["steps"] == record["steps"]  # sampling is seeded per episode


def test_an_exported_checkpoint_is_float16_with_its_stop_rule_and_the_agent_plays_it(tiny_run, tmp_path):
    from skena_baselines.flodiff.agent import FloDiffAgent
    from skena_baselines.flodiff.export import export

    straight = tiny_run.flodiff.straight
    out = export(straight, stop_distance=0.75, replan_every=6, weights=tmp_path / "weights")
    shipped = torch.load(out, weights_only=True)
    trained_model = torch.load(straight / "model.pt", weights_only=True)["model"]
    assert all(v.dtype == torch.float16 for v in shipped["model"].values() if v.is_floating_point())
    assert shipped["model"].keys() == trained_model.keys()
    assert shipped["meta"]["stop_distance"] == 0.75 and shipped["meta"]["replan_every"] == 6
    assert (tmp_path / "weights" / "flodiff_curve.png").stat().st_size > 0  # redrawn from the run's log
    agent = FloDiffAgent(checkpoint=str(out))
    assert agent.stop_distance == 0.75 and agent.replan_every == 6


def observation(pose, size: int = 64, sketch: int = 128) -> dict[str, np.ndarray]:
    return {
        "depth": np.full((size, size, 1), 2.0, np.float32),
        "sketch": np.full((sketch, sketch, 3), 255, np.uint8),
        "sketch_start": np.array([0.3, 0.5], np.float32),
        "sketch_goal": np.array([0.7, 0.5], np.float32),
        "sketch_heading": np.array([0.0], np.float32),
        "pose": np.asarray(pose, np.float32),
    }


def test_the_agent_stops_on_its_distance_estimate_and_replans_after_a_blocked_step(tiny_run):
    from skena_bench.agents import EpisodeStart
    from skena_bench.config import TaskConfig
    from skena_bench.core import Episode

    straight = tiny_run.flodiff.straight
    agent = FloDiffAgent(checkpoint=str(straight / "model.pt"))
    episode = Episode("e", "s", (0.0, 0.0), 0.0, (3.0, 0.0), 3.0, 3.0)
    start = EpisodeStart(episode_id=episode.episode_id, seed=3, task=TaskConfig())
    agent.stop_distance = float("inf")
    agent.reset(start)
    assert agent.act(observation([0, 0, 0])) == STOP
    agent.stop_distance = -float("inf")
    agent.replan_every = 100
    agent.reset(start)
    yaw, actions = 0.0, []
    while not actions or (actions[-1] != FORWARD and len(actions) < 30):  # turn (as the env would) until it steps
        actions.append(agent.act(observation([0, 0, yaw])))
        yaw += {LEFT: 1, RIGHT: -1}.get(actions[-1], 0) * math.radians(30)
    assert actions[-1] == FORWARD
    plan = agent._slots[0].plan.copy()  # reset and act play slot 0
    agent.act(observation([0, 0, yaw]))  # the forward step did not move it: blocked, so a new plan is drawn
    assert not np.array_equal(agent._slots[0].plan, plan)
    assert len(agent.trace()["distance"]) == len(actions) + 1


def test_the_agent_refuses_a_missing_or_broken_checkpoint(tmp_path):
    with pytest.raises(CheckpointError, match="train one with"):
        FloDiffAgent(checkpoint=str(tmp_path / "missing.pt"))
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="is not a FloDiff checkpoint"):
        FloDiffAgent(checkpoint=str(broken))


def test_the_shipped_checkpoint_loads_with_its_model_card():
    path = WEIGHTS / "flodiff.pt"
    assert path.is_file(), "the package ships FloDiff's weights"
    assert path.stat().st_size < 20e6
    assert (WEIGHTS / "flodiff.md").is_file() and (WEIGHTS / "flodiff_curve.png").is_file()
    agent = FloDiffAgent()
    assert agent.checkpoint == str(path) and agent.resolution == 64 and agent.sketch_size == 128
