"""SkeNavigator's task-v2 architecture (issue 27): a tiny ``--task-version 2`` run and its agent under task v2, the
heading-free marker vector and DAGP, STOP by the distance head, and old checkpoints loading as they were trained."""

from __future__ import annotations

import csv
import math
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import torch
from skena_baselines.common import sketch_to_start_frame
from skena_baselines.skenavigator.agent import WEIGHTS, SkeNavigatorAgent
from skena_baselines.skenavigator.model import ModelConfig, SkeNavigatorNet
from skena_baselines.skenavigator.train import (
    TASK_V2,
    TASK_V2_DAGP,
    TASK_V2_MAP,
    DaggerEpisodes,
    DemoEpisodes,
    imitation_loss,
)
from skena_baselines.skenavigator.train import main as train_main

from tests.training_fixtures import SKENAVIGATOR_TINY, collect_v2_demos, trained_here

V2_CONFIG = ModelConfig(**TASK_V2, **TASK_V2_MAP, **TASK_V2_DAGP)
"""The full model as ``--task-version 2`` builds it."""
NEW_KEYS = ("heading_input", "map_explored", "dagp_marker_prior", "distance_head", "goal_loss_metres")
"""The ``ModelConfig`` options of issue 27 (a checkpoint older than them lacks them)."""


@pytest.fixture(scope="module")
def v2_demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three train episodes of demonstrations under task v2 (no heading; ``distance`` per step)."""
    return collect_v2_demos(tmp_path_factory.mktemp("skenavigator-v2-demos") / "demos")


@pytest.fixture(scope="module")
def v2_run(v2_demos: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(the demonstrations, a tiny ``--task-version 2`` run of the full model on them: two BC updates, one DAgger
    round, two PPO updates)."""
    out = tmp_path_factory.mktemp("skenavigator-v2") / "run"
    trained_here(train_main, "--out", str(out), "--demos", str(v2_demos), "--task-version", "2", *SKENAVIGATOR_TINY)
    return v2_demos, out


def sketch_obs(heading: float | None, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    obs = {
        "sketch": (torch.rand(1, 3, 128, 128, generator=g) * 255).to(torch.uint8),
        "sketch_start": torch.tensor([[0.3, 0.7]]),
        "sketch_goal": torch.tensor([[0.8, 0.2]]),
    }
    if heading is not None:
        obs["sketch_heading"] = torch.tensor([[heading]])
    return obs


# -- the trainer ----------------------------------------------------------------------------------------------------


def test_a_tiny_task_v2_run_trains_every_phase_with_the_distance_loss(v2_run):
    _, out = v2_run
    for name in ("model.pt", "model.json", "log.csv", "curve.png", "checkpoint.pt"):
        assert (out / name).is_file(), name
    saved = torch.load(out / "model.pt", weights_only=True)
    assert ModelConfig(**saved["config"]) == V2_CONFIG and saved["meta"]["task_version"] == "2"
    assert V2_CONFIG.map_size == 128 and V2_CONFIG.map_cell == 0.25
    with (out / "log.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["phase"] for r in rows] == ["bc", "bc", "dagger", "ppo", "ppo"]
    assert all(math.isfinite(float(r["distance_loss"])) and float(r["distance_loss"]) > 0 for r in rows)


def test_a_task_v2_run_killed_in_every_phase_and_resumed_ends_with_the_same_weights(v2_run, tmp_path):
    """The distance labels (demonstrations', DAgger's, PPO's) keep ``--resume`` exact: halted in BC, in DAgger and
    in PPO and resumed, the run ends with the straight run's weights and log."""
    demos, straight = v2_run
    resumed = tmp_path / "resumed"
    common = ["--out", str(resumed), "--demos", str(demos), "--task-version", "2", *SKENAVIGATOR_TINY]
    for halt in (1, 3, 4):  # in BC, in DAgger, in PPO
        again = ["--resume"] if halt > 1 else []
        assert f"halted after {halt} updates" in trained_here(train_main, *common, "--halt-after-updates", str(halt),
                                                              *again)  # fmt: skip
    assert "resumed" in trained_here(train_main, *common, "--resume")
    a = torch.load(straight / "model.pt", weights_only=True)["model"]
    b = torch.load(resumed / "model.pt", weights_only=True)["model"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    drop_wall = [r.split(",")[:4] + r.split(",")[5:] for r in (straight / "log.csv").read_text().splitlines()]
    again_rows = [r.split(",")[:4] + r.split(",")[5:] for r in (resumed / "log.csv").read_text().splitlines()]
    assert drop_wall == again_rows


def test_the_task_v2_config_of_each_variant_has_the_map_and_dagp_options_only_where_it_has_those():
    from skena_baselines.skenavigator.train import Args, model_config

    configs = {v: model_config(Args(out="x", variant=v, task_version="2")) for v in ("full", "map", "depth", "rgbd")}
    assert all(not c.heading_input and c.distance_head and c.goal_loss_metres for c in configs.values())
    assert configs["map"].map_size == 128 and not configs["map"].map_explored and configs["map"].dagp_marker_prior
    assert configs["depth"].map_size == ModelConfig().map_size and not configs["depth"].map_explored
    assert model_config(Args(out="x", variant="full")) == ModelConfig()  # task v1: today's config


def test_dagger_episodes_of_an_older_checkpoint_load_and_skip_the_distance_loss(v2_run):
    demos, _ = v2_run
    torch.manual_seed(0)
    net = SkeNavigatorNet(V2_CONFIG)
    episode = DemoEpisodes(str(demos), V2_CONFIG, "2")[0]
    assert episode.distance is not None and "sketch_heading" not in episode.sketch
    old = {k: v for k, v in vars(episode).items() if k != "distance"}  # as a checkpoint before the distance head
    aggregate = DaggerEpisodes()
    aggregate.load_state_dict([old])
    assert aggregate.episodes[0].distance is None
    with torch.no_grad():
        _, without = imitation_loss(net, aggregate.episodes, 1.0)
        _, labelled = imitation_loss(net, [episode], 1.0)
    assert without["distance_loss"] == 0.0 and labelled["distance_loss"] > 0.0
    assert without["ce"] == pytest.approx(labelled["ce"])


def test_held_out_episodes_are_never_trained_on_and_their_metrics_are_logged(v2_demos, tmp_path):
    """``--holdout-episodes 1``: BC draws only the first two of the three episodes, and the log's held-out columns
    hold the accuracy, DAGP's goal error and the distance error of the third, as ``holdout_metrics`` computes them
    (the same whatever the chunk size)."""
    from skena_baselines.skenavigator.train import Batches, holdout_metrics

    demos = DemoEpisodes(str(v2_demos), V2_CONFIG, "2", holdout=1)
    assert (demos.trainable, list(demos.held_out())) == (2, [2])
    drawn: list[int] = []

    class Watched:
        trainable = demos.trainable

        def __len__(self) -> int:
            return len(demos)

        def __getitem__(self, i: int):
            drawn.append(i)
            return demos[i]

    rng = np.random.default_rng(0)
    for _ in range(20):
        Batches(4, Watched()).draw(rng)  # type: ignore[arg-type]
        Batches(4, Watched(), [demos[0]]).draw(rng)  # type: ignore[arg-type]
    assert set(drawn) == {0, 1}

    out = tmp_path / "run"
    argv = ["--out", str(out), "--demos", str(v2_demos), "--task-version", "2", "--bc-updates", "2", "--bc-episodes",
            "2", "--holdout-episodes", "1", "--holdout-every", "1"]  # fmt: skip
    printed = trained_here(train_main, *argv)
    assert "held out (1 episodes): accuracy" in printed
    with (out / "log.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["phase"] for r in rows] == ["bc", "bc"]
    last = {k: float(v) for k, v in rows[-1].items() if k.startswith("holdout_") and v}
    assert 0.0 <= last["holdout_accuracy"] <= 1.0 and last["holdout_goal_error_0"] > 0.0
    assert last["holdout_distance_error"] > 0.0

    net = SkeNavigatorNet(V2_CONFIG)
    net.load_state_dict(torch.load(out / "model.pt", weights_only=True)["model"])
    episodes = [demos[i] for i in range(3)]
    whole, chunked = holdout_metrics(net, episodes, chunk=3), holdout_metrics(net, episodes, chunk=1)
    assert whole.keys() == chunked.keys() and all(whole[k] == pytest.approx(chunked[k], abs=1e-5) for k in whole)
    with torch.no_grad():
        _, stats = imitation_loss(net.eval(), episodes, 1.0)
    assert whole["holdout_accuracy"] == pytest.approx(stats["accuracy"], abs=1e-6)
    held = holdout_metrics(net, [demos[2]])
    assert held["holdout_accuracy"] == pytest.approx(last["holdout_accuracy"], abs=1e-5)

    from skena_baselines.skenavigator.heldout import by_step

    rows = by_step(out)  # the checkpoint on its held-out episode, by band of steps
    assert rows[-1]["steps"] == "all" and rows[-1]["count"] == len(demos[2].expert)
    assert rows[-1]["accuracy"] == pytest.approx(last["holdout_accuracy"], abs=1e-5)
    assert sum(r["count"] for r in rows[:-1]) == rows[-1]["count"]


def test_dagger_episodes_are_checkpointed_as_actions_and_replayed_bit_for_bit(tmp_path):
    """A checkpoint holds DAgger's episodes as (index, actions), kilobytes where the frames take megabytes, and
    ``rebuild`` replays them to the same frames, labels, distances and sketch."""
    from skena_baselines.skenavigator.train import Args, Slot, dagger_episode, make_env

    args = Args(out=str(tmp_path / "run"), task_version="2", dagger_max_steps=12)
    torch.manual_seed(0)
    net = SkeNavigatorNet(V2_CONFIG).eval()
    aggregate = DaggerEpisodes()
    with make_env(args, V2_CONFIG) as env, torch.no_grad():
        slot = Slot(env, V2_CONFIG)
        for index in (5, 17):
            episode, _ = dagger_episode(net, slot, index, 0.5, np.random.default_rng(index), args)
            aggregate.add(episode, index)
        state = aggregate.state_dict()
        assert state == {"replay": [(5, [int(a) for a in aggregate.episodes[0].action]),
                                    (17, [int(a) for a in aggregate.episodes[1].action])]}  # fmt: skip
        again = DaggerEpisodes()
        again.load_state_dict(state)
        assert again.pending and not again.episodes
        assert again.rebuild(Slot(env, V2_CONFIG), V2_CONFIG) == 2 and not again.pending
    for a, b in zip(aggregate.episodes, again.episodes, strict=True):
        for name, value in vars(a).items():
            other = getattr(b, name)
            if isinstance(value, dict):
                assert value.keys() == other.keys() and all(np.array_equal(value[k], other[k]) for k in value)
            elif value is None:
                assert other is None
            else:
                assert np.array_equal(value, other), name
    assert again.state_dict() == state


def test_rollouts_stop_by_the_distance_head_and_sample_only_the_moves():
    """DAgger's and PPO's policy plays as the agent does: STOP exactly where the predicted distance is at most the
    threshold (log-probability 0, not the policy's choice), a move from the moves' probabilities elsewhere, the same
    draws whichever rows stop; without the head, the whole policy is sampled."""
    from skena_baselines.skenavigator.train import rollout_action

    logits = torch.tensor([[9.0, 0.0, 0.0, 0.0], [9.0, 0.0, 5.0, 0.0], [-9.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 7.0]])
    distance = torch.tensor([0.5, 3.0, 0.8, 0.81])
    torch.manual_seed(0)
    action, logprob, chosen = rollout_action(logits, distance, 0.8)
    assert action[0] == 0 and action[2] == 0 and action[1] != 0 and action[3] != 0  # STOP iff distance <= 0.8
    assert chosen.tolist() == [0.0, 1.0, 0.0, 1.0] and logprob[0] == 0 and logprob[2] == 0
    moves = torch.log_softmax(logits[:, 1:], dim=1)
    assert torch.allclose(logprob[[1, 3]], moves[[1, 3], action[[1, 3]] - 1], atol=1e-6)
    torch.manual_seed(0)
    far, _, _ = rollout_action(logits, torch.full((4,), 50.0), 0.8)
    assert torch.equal(far[[1, 3]], action[[1, 3]])  # the same draws whichever rows stop
    counts = torch.zeros(4)
    for seed in range(300):
        torch.manual_seed(seed)
        counts[rollout_action(logits[1:2], torch.tensor([3.0]), 0.8)[0][0]] += 1
    assert counts[0] == 0 and counts[2] > 250  # the STOP logit of 9 is never sampled; TURN_LEFT's 5 dominates
    torch.manual_seed(0)
    whole, whole_logprob, ones = rollout_action(logits, None, 0.8)
    assert ones.tolist() == [1.0] * 4
    assert torch.allclose(whole_logprob, torch.log_softmax(logits, 1)[range(4), whole], atol=1e-6)


def test_a_snapshot_rewrites_the_log_as_the_checkpoint_holds_it(v2_run, tmp_path):
    """A killed run's log may hold rows after its last checkpoint; the snapshot keeps the checkpoint's rows (what
    ``--resume`` continues from) and draws their curve; no checkpoint: a clear error."""
    import shutil

    from skena_baselines.skenavigator.snapshot import main as snapshot_main
    from skena_baselines.skenavigator.snapshot import snapshot

    from skena_bench.errors import UserError

    _, out = v2_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    kept = (run / "log.csv").read_text()
    with (run / "log.csv").open("a") as f:
        f.write("bc,999,0,0,0,0,0,0,0,0\n")
    (run / "curve.png").unlink()
    assert snapshot_main([str(run)]) == 0
    assert (run / "log.csv").read_text() == kept and (run / "curve.png").stat().st_size > 0
    assert snapshot(run)["phase"] == "done"
    with pytest.raises(UserError, match="no checkpoint; give the --out directory"):
        snapshot(tmp_path)
    from skena_baselines.skenavigator.heldout import by_step

    with pytest.raises(UserError, match="trained without --holdout-episodes"):
        by_step(run)


def test_holding_out_every_demonstration_is_refused(v2_demos, tmp_path):
    from skena_bench.errors import InvalidArgument

    with pytest.raises(InvalidArgument, match="have 3 episodes; hold out fewer"):
        DemoEpisodes(str(v2_demos), V2_CONFIG, "2", holdout=3)
    with pytest.raises(InvalidArgument, match="--holdout-episodes holds out demonstration episodes"):
        from skena_baselines.skenavigator.train import Args

        Args(out=str(tmp_path / "x"), holdout_episodes=5).check()


# -- the network ----------------------------------------------------------------------------------------------------


def test_the_v2_marker_vector_and_dagp_do_not_depend_on_the_heading():
    torch.manual_seed(0)
    net = SkeNavigatorNet(V2_CONFIG).eval()
    assert net.markers_width == SkeNavigatorNet.MARKERS_NO_HEADING
    g = torch.Generator().manual_seed(1)
    maps = torch.rand(3, 2, 128, 128, generator=g) > 0.7
    with torch.no_grad():
        codes = [net.encode_sketch(sketch_obs(h)) for h in (None, 0.4, 2.5, float("nan"))]
        goals = [net.dagp(maps[:, 0], c["tokens"].expand(3, -1, -1), None, maps[:, 1])[0] for c in codes]
    for code, goal in zip(codes[1:], goals[1:]):
        assert all(torch.equal(code[k], codes[0][k]) for k in code)
        assert torch.equal(goal, goals[0])
    start, goal_marker = sketch_obs(None)["sketch_start"], sketch_obs(None)["sketch_goal"]
    offset = goal_marker - start  # in the sketch's image axes, not turned by any heading
    assert torch.allclose(codes[0]["markers"], torch.cat([start, goal_marker, offset, offset.norm(dim=1)[:, None]], 1))
    assert net.dagp.head[0].in_features == 2 * V2_CONFIG.token_dim  # no marker prior
    with pytest.raises(ValueError, match="map_explored"):
        net.dagp(maps[:, 0], codes[0]["tokens"].expand(3, -1, -1))
    with torch.no_grad():  # the explored channel is read: another one moves the goal
        moved, _ = net.dagp(maps[:, 0], codes[0]["tokens"].expand(3, -1, -1), None, ~maps[:, 1])
    assert not torch.equal(moved, goals[0])


def test_a_v1_model_still_reads_the_heading_and_refuses_an_observation_without_it():
    torch.manual_seed(0)
    net = SkeNavigatorNet(ModelConfig()).eval()
    with torch.no_grad():
        a, b = net.encode_sketch(sketch_obs(0.4)), net.encode_sketch(sketch_obs(2.5))
    assert not torch.equal(a["markers"], b["markers"]) and not torch.equal(a["tokens"], b["tokens"])
    with pytest.raises(ValueError, match="no sketch_heading"):
        net.encode_sketch(sketch_obs(None))


# -- the agent ------------------------------------------------------------------------------------------------------


def test_the_task_v2_agent_plays_an_episode_through_the_runner_under_task_v2(v2_run, tmp_path):
    from tests.conftest import evaluate

    _, out = v2_run
    agent = SkeNavigatorAgent(checkpoint=str(out / "model.pt"))
    assert agent.task_versions == ("2",) and SkeNavigatorAgent.task_versions == ("1",)
    results = evaluate(tmp_path, agent="skenavigator", checkpoint=str(out / "model.pt"), episodes=1, renderer="fast",
                       resolution=None)  # fmt: skip
    [record] = results["episodes"]
    assert record["error"] is None and record["steps"] >= 1
    assert results["task"]["version"] == "2"


class NoHeading(dict):
    """A task-v2 observation that fails the test if anything asks it for ``sketch_heading``."""

    def __getitem__(self, key):
        assert key != "sketch_heading", "the task-v2 agent read sketch_heading"
        return super().__getitem__(key)


def play_steps(agent: SkeNavigatorAgent, steps: int) -> list[int]:
    """The agent's actions over the first ``steps`` steps of val_unseen_high episode 0 under task v2 (to STOP)."""
    from skena_bench.agents import EpisodeStart
    from skena_bench.env import SkeNaEnv

    env = SkeNaEnv(split="val_unseen_high", renderer="fast", resolution=agent.resolution,
                   sketch_size=agent.sketch_size, task_version="2")  # fmt: skip
    obs, _ = env.reset(seed=0, options={"episode_index": 0})
    assert "sketch_heading" not in obs
    agent.reset(EpisodeStart(episode_id=env.episode.episode_id, seed=0, task=env.task))
    actions = []
    for _ in range(steps):
        actions.append(agent.act(NoHeading(obs)))
        obs, _, terminated, truncated, _ = env.step(actions[-1])
        if terminated or truncated:
            break
    env.close()
    return actions


def test_the_distance_head_decides_stop(v2_run):
    _, out = v2_run
    agent = SkeNavigatorAgent(checkpoint=str(out / "model.pt"))
    agent.stop_threshold = 0.0  # the STOP-probability rule would STOP at once: it must not be the one used
    [linear] = [m for m in agent.net.distance.modules() if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        linear.weight.zero_()
        linear.bias.fill_(50.0)  # predicts 500 m: never STOP
    far = play_steps(agent, 6)
    assert len(far) == 6 and 0 not in far
    with torch.no_grad():
        linear.bias.fill_(-50.0)  # predicts ~0 m: STOP at once
    assert play_steps(agent, 6) == [0]
    agent.stop_distance = -1.0  # nothing is that near: the moves again
    assert 0 not in play_steps(agent, 3)


def test_a_checkpoint_without_the_new_keys_loads_with_the_old_behaviour():
    saved = torch.load(WEIGHTS / "skenavigator.pt", weights_only=True)
    assert not set(NEW_KEYS) & set(saved["config"])  # the shipped weights predate issue 27
    assert set(NEW_KEYS) <= {f.name for f in fields(ModelConfig)}
    agent = SkeNavigatorAgent()
    c = agent.config
    assert c.heading_input and not c.map_explored and c.dagp_marker_prior and not c.distance_head
    assert not c.goal_loss_metres and agent.task_versions == ("1",) and agent.net.distance is None
    assert agent.net.markers_width == SkeNavigatorNet.MARKERS == 9
    weights = saved["model"]
    assert weights["dagp.head.0.weight"].shape[1] == 2 * c.token_dim + 3  # the marker prior, as trained
    assert weights["dagp.map_tokens.0.weight"].shape[1] == c.rays + 4  # no explored channel
    with torch.no_grad():  # the marker vector as it was: sin / cos of the heading, the offset in start-frame axes
        obs = sketch_obs(0.4)
        markers = agent.net.encode_sketch(obs)["markers"]
    heading = obs["sketch_heading"].reshape(-1)
    turned = sketch_to_start_frame(obs["sketch_goal"][:, None], obs["sketch_start"], heading)[:, 0]
    expected = torch.cat([obs["sketch_start"], obs["sketch_goal"], torch.sin(heading)[:, None],
                          torch.cos(heading)[:, None], turned, turned.norm(dim=1, keepdim=True)], 1)  # fmt: skip
    assert torch.equal(markers, expected) and np.isfinite(markers.numpy()).all()


def test_the_probe_tunes_the_distance_stop_and_refuses_it_without_the_head(v2_run):
    """``probe --rule distance:D`` plays train episodes with the distance head's STOP at D metres (a huge D stops at
    the first step); a checkpoint without the head is refused with what to give instead."""
    from skena_baselines.skenavigator.probe import probe

    _, run = v2_run
    scores = probe(str(run / "model.pt"), "full", "distance:1000", episodes=2)
    assert scores["stopped"] == 1.0 and scores["steps"] == 1.0
    shipped = Path(__file__).resolve().parents[1] / "baselines" / "skenavigator" / "weights" / "skenavigator.pt"
    with pytest.raises(SystemExit, match="has no distance head"):
        probe(str(shipped), "full", "distance:0.8", episodes=1)
