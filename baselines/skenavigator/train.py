"""Train SkeNavigator (or one of its ablations): behaviour cloning, DAgger, then PPO with DAGP's goal loss.

    python -m skena_baselines.skenavigator.train --out runs/skenavigator --variant full \\
        --demos DEMOS --bc-updates 3000 --dagger-rounds 4 --total-steps 200000

One file, top to bottom, in the manner of CleanRL's ``ppo_atari_lstm.py``: arguments, helpers, then ``train`` and
its three phases in order, each one loop. Why not stable-baselines3 (or sb3-contrib's RecurrentPPO): the policy is
a GRU whose input holds DAGP's goal prediction, trained jointly with an auxiliary L2 loss against a per-step label
(the true goal in the start frame, ``info["goal"]``) that PPO's rollout buffer has no place for; the sketch is
encoded once per episode, not once per step as an SB3 features extractor must; and the exploration map is state
the agent builds, not an observation. Forcing that through SB3's buffers and policies would hide more than the
~150 lines of PPO below.

Phases (each optional; a run may be resumed in any of them):

1. **BC** on expert demonstrations (``skena-bench demos collect``): whole episodes through the GRU, cross-entropy
   against the expert's action plus the goal loss. Our deviation from the paper (which trains with PPO alone):
   on a 2-core CPU, PPO from scratch gets nowhere in the hours we have (SPEC section 7).
2. **DAgger**: the current policy drives (the expert's action is executed with probability ``beta``, decaying
   per round); every visited state is labelled with the expert's action (``expert_labels``) and added to the
   training episodes, which are then trained on as in BC. This teaches recovering from the policy's own
   mistakes, which BC on the expert's states alone never sees.
3. **PPO** as published (SPEC section 6): rollouts of 150 steps, 4 epochs, GAE gamma 0.99 / lambda 0.95,
   learning rate and clip range decayed linearly, the paper's reward, loss L_PPO + 1.0 L_goal, AdamW with weight
   decay 0.01. The critic first learns alone for ``critic_warmup`` updates so that a fresh value head does not
   pull the cloned policy around.

Task versions (``--task-version``): 1 (the default; the shipped models) trains today's configs, which read the
start heading; 2 (the paper's task: no heading) trains the task-v2 architecture of issue 27 (``TASK_V2``): no
heading input, an explored channel in DAGP's map RMD, no marker prior in DAGP's head, a distance-to-goal head
(trained in every phase with ``--distance-coef`` against the geodesic distance: the demonstrations' ``distance``,
the env's ``info["distance_to_goal"]`` in DAgger and PPO) and the goal loss in metres, on 128 map cells of 0.25 m.

Resume (``skena_baselines.training.Run``): a checkpoint (every ``checkpoint_minutes``) holds the weights, the
phase's optimiser, every random generator, the log so far, DAgger's episodes and, in PPO, each env's episode (its
index and the actions taken since its reset; the env is deterministic, so replaying them restores the exact state,
exploration map included) and the GRU's state. ``--resume`` continues a killed run exactly: the same final weights
and log as a run never stopped.

Outputs in ``--out``: ``checkpoint.pt`` (resume state), ``model.pt`` (the weights and config an agent loads, written
at the end), ``model.json``, ``log.csv`` (one row per update) and ``curve.png``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from skena_baselines.common import parameter_count
from skena_baselines.skenavigator.model import ModelConfig, SkeNavigatorNet, distance_loss, goal_loss
from skena_baselines.training import Progress, Run, RunArgs, cli_main, open_demos
from torch.nn import functional as F

from skena_bench.dataset.splits import Split
from skena_bench.env_spec import EnvSpec
from skena_bench.errors import InvalidArgument
from skena_bench.nav.mapping import ExplorationMap, MapConfig

VARIANTS = {
    "depth": {"use_map": False, "use_dagp": False, "use_rgb": False},
    "rgbd": {"use_map": False, "use_dagp": False, "use_rgb": True},
    "map": {"use_map": True, "use_dagp": False, "use_rgb": False},
    "full": {"use_map": True, "use_dagp": True, "use_rgb": False},
}
"""The model of each agent: ``skenavigator-depth``, ``-rgbd``, ``-map`` and ``skenavigator`` (full)."""
TASK_V2 = {"heading_input": False, "distance_head": True, "goal_loss_metres": True, "cnn_features": 128}
"""What ``--task-version 2`` sets on top of a variant's flags (issue 27): no heading input (task v2 gives none), the
distance-to-goal head for STOP, DAGP's goal loss in metres (it matters only with DAGP), and 128 features per CNN
(not 256): the full model has 3.3 M parameters instead of 4.6 M, so a checkpoint with AdamW's state stays under the
50 MB a committed checkpoint may take (40 MB), and an imitation update costs a third less on a CPU."""
TASK_V2_MAP = {"map_size": 128, "map_cell": 0.25}
"""And, where the variant has a map: 128 cells of 0.25 m (the same 16 m each way as task v1's 64 of 0.5 m, at
cells fine enough for a doorway)."""
TASK_V2_DAGP = {"map_explored": True, "dagp_marker_prior": False}
"""And, where the variant has DAGP: the explored channel in the map's RMD tokens, no marker offset in its head."""
TASK_VERSIONS = ("1", "2")
START_ACTION = 4
"""The previous-action input at an episode's first step."""


NOT_OPTIONS = ("split", "resolution", "sketch_size", "rgb", "expert_labels", "sketch_shuffle", "user_sketches")
"""Env settings the trainer sets itself: the train split, the sensors of the model (its variant's ``ModelConfig``)
and the expert's labels; the val splits' controls do not apply."""


@dataclass(frozen=True, kw_only=True)
class Args(RunArgs, EnvSpec):
    """Every setting of a training run (``--help`` lists them): the run's (``RunArgs``), the training envs'
    (``EnvSpec``, with a trainer's defaults) and the algorithm's."""

    split: Split = Split.TRAIN
    """The split the envs play: train (the val splits are for evaluation only)."""
    task_version: str | None = "1"
    """Task version of the training envs and demonstrations: 1, the start heading given (today's models read it),
    or 2, no heading (the task-v2 architecture: no heading input, a distance head for STOP; module docstring)."""
    expert_labels: bool = True
    """The expert's action in every step's info: DAgger's labels and the paper reward's imitation term."""
    renderer: str = "fast"
    """Depth renderer of the training envs (rgbd needs tiny)."""
    reward: str = "paper"
    """Reward preset of the env (paper: r_d 2.0, r_i 0.05, r_s 10)."""
    variant: str = "full"
    """Model: full (depth + map + DAGP), map (depth + map), depth (depth only), rgbd (RGB-D)."""
    demos: str | None = None
    """Expert demonstrations for BC (a `skena-bench demos collect` directory); needed when bc_updates > 0."""
    bc_updates: int = 0
    """BC updates on the demonstrations (one batch of whole episodes each)."""
    bc_episodes: int = 16
    """Episodes per BC (and DAgger) batch."""
    holdout_episodes: int = 0
    """The last this many demonstration episodes are never trained on: the held-out set whose action accuracy, DAGP
    goal error and distance error are logged every ``holdout_every`` updates of BC and DAgger (``holdout_*``)."""
    holdout_every: int = 250
    """Updates between held-out evaluations (and one at the end of BC and of each DAgger round)."""
    stop_weight: float = 1.0
    """Weight of the STOP label in the imitation cross-entropy (STOP is one label per episode)."""
    bc_lr: float = 3e-4
    """Learning rate of BC and DAgger (AdamW), cosine-decayed to a tenth over each phase."""
    dagger_rounds: int = 0
    """DAgger rounds after BC (each: collect dagger_episodes with the policy, then dagger_updates updates)."""
    dagger_episodes: int = 64
    """Episodes the policy drives per DAgger round."""
    dagger_updates: int = 300
    """Updates per DAgger round, on a mix of the demonstrations and every DAgger episode so far."""
    dagger_beta: float = 0.5
    """Probability of executing the expert's action in the first DAgger round (halved every round)."""
    dagger_max_steps: int = 250
    """DAgger episodes are cut after this many steps (a lost policy teaches little after that)."""
    rollout_stop_distance: float = 0.8
    """With the distance head (task v2): DAgger's and PPO's policy STOPs when the head predicts the goal at most
    this near (metres) and samples among the three moves otherwise, as the agent plays; PPO's probabilities are
    then the moves' (``rollout_action``)."""
    total_steps: int = 0
    """PPO env steps (0: no PPO)."""
    num_envs: int = 4
    """PPO envs, stepped in this process."""
    rollout: int = 150
    """Steps per env per PPO rollout (as published)."""
    epochs: int = 4
    """PPO epochs per rollout (as published)."""
    minibatches: int = 2
    """PPO minibatches per epoch (split by env, so each keeps whole sequences)."""
    lr: float = 1e-5
    """PPO learning rate, decayed linearly to 0 (as published)."""
    clip: float = 0.2
    """PPO clip range, decayed linearly to 0 with the learning rate."""
    gamma: float = 0.99
    """Discount (as published)."""
    gae_lambda: float = 0.95
    """GAE lambda (the paper's tau)."""
    entropy_coef: float = 0.01
    """Entropy bonus weight."""
    value_coef: float = 0.5
    """Value loss weight."""
    goal_coef: float = 1.0
    """Weight of DAGP's goal loss (1.0 as published) in every phase."""
    distance_coef: float = 1.0
    """Weight of the distance head's loss (L1 on log(1 + d), d the geodesic distance in metres) in every phase;
    only models with the distance head (task v2) have one."""
    weight_decay: float = 0.01
    """AdamW weight decay (as published)."""
    max_grad_norm: float = 0.5
    """Gradient norm clip."""
    critic_warmup: int = 5
    """First PPO updates that train only the critic (and the goal loss)."""

    def check(self) -> None:
        super().check()
        if self.variant not in VARIANTS:
            raise InvalidArgument(f"--variant {self.variant!r}; choose one of {', '.join(VARIANTS)}")
        if self.task_version not in TASK_VERSIONS:
            raise InvalidArgument(f"--task-version {self.task_version}: SkeNavigator trains on task v1 (today's "
                                  "models, which read the start heading) or v2 (no heading); give 1 or 2")  # fmt: skip
        if not self.rollout_stop_distance >= 0:
            raise InvalidArgument(f"--rollout-stop-distance {self.rollout_stop_distance}: give metres, at least 0")
        if self.distance_coef < 0:
            raise InvalidArgument(f"--distance-coef {self.distance_coef}: give a weight of at least 0")
        if self.holdout_episodes < 0 or self.holdout_every < 1:
            raise InvalidArgument("--holdout-episodes must be at least 0 and --holdout-every at least 1")
        if self.holdout_episodes and not self.demos:
            raise InvalidArgument("--holdout-episodes holds out demonstration episodes: give --demos DIR")
        if self.bc_updates > 0 and not self.demos:
            raise InvalidArgument("--bc-updates needs --demos DIR (collect them with `skena-bench demos collect`)")
        if self.num_envs % self.minibatches:
            raise InvalidArgument(f"--num-envs {self.num_envs} is not a multiple of --minibatches {self.minibatches}")
        if self.variant == "rgbd" and self.renderer == "fast":
            raise InvalidArgument("--variant rgbd needs RGB: add --renderer tiny (the fast renderer draws depth only)")


def model_config(args: Args) -> ModelConfig:
    """The network of the run: its variant's flags, and under task v2 the task-v2 architecture (``TASK_V2``; the
    map's and DAGP's options only where the variant has a map, or DAGP)."""
    flags: dict[str, Any] = dict(VARIANTS[args.variant])
    if args.task_version == "2":
        flags.update(TASK_V2)
        if flags["use_map"]:
            flags.update(TASK_V2_MAP)
        if flags["use_dagp"]:
            flags.update(TASK_V2_DAGP)
    return ModelConfig(**flags)


# -- observations as tensors ---------------------------------------------------------------------------------------


def map_config(config: ModelConfig) -> MapConfig:
    """The exploration map the network reads: ``map_size`` cells of ``map_cell`` metres, start at the centre."""
    return MapConfig(size=config.map_size, cell=config.map_cell)


def sketch_keys(config: ModelConfig) -> tuple[str, ...]:
    """The sketch part of an observation the model reads: ``sketch_heading`` only with ``heading_input``."""
    return ("sketch", "sketch_start", "sketch_goal") + (("sketch_heading",) if config.heading_input else ())


def sketch_tensors(obs: dict[str, np.ndarray], config: ModelConfig) -> dict[str, torch.Tensor]:
    """An env observation's sketch part the model reads, as a batch of one (the sketch channels first)."""
    out = {"sketch": torch.from_numpy(np.ascontiguousarray(obs["sketch"].transpose(2, 0, 1)))[None]}
    for key in sketch_keys(config)[1:]:
        out[key] = torch.from_numpy(obs[key])[None]
    return out


def stack_codes(codes: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """One batch from per-episode dicts of tensors (sketch codes, or sketch observations), concatenated key by key."""
    return {k: torch.cat([c[k] for c in codes]) for k in codes[0]}


def step_tensors(obs: list[dict[str, np.ndarray]], maps: list[ExplorationMap], config: ModelConfig):
    """Per-step inputs of a batch of env observations (the maps already updated with them)."""
    out = {
        "depth": torch.from_numpy(np.stack([o["depth"][..., 0] for o in obs]))[:, None],
        "pose": torch.from_numpy(np.stack([o["pose"] for o in obs])),
    }
    if config.use_rgb:
        out["rgb"] = torch.from_numpy(np.stack([o["rgb"].transpose(2, 0, 1) for o in obs]))
    if config.use_map:
        out["map"] = torch.from_numpy(np.stack([np.stack([m.obstacles, m.explored]) for m in maps]))
    return out


# -- episodes for imitation: demonstrations and DAgger --------------------------------------------------------------


@dataclass
class ImitationEpisode:
    """One episode's steps for BC: observations, the expert's labels, and the episode's sketch."""

    depth_mm: np.ndarray  # (T, H, W) uint16 millimetres, as demonstrations store it (small checkpoints)
    pose: np.ndarray  # (T, 3)
    action: np.ndarray  # (T,) the action taken (the previous-action input is built from it)
    expert: np.ndarray  # (T,) the label
    goal: np.ndarray  # (T, 2) start frame
    sketch: dict[str, np.ndarray]  # sketch (3, S, S) uint8, sketch_start, sketch_goal (, sketch_heading: task v1)
    rgb: np.ndarray | None = None  # (T, 3, H, W) uint8 with the RGB-D variant
    distance: np.ndarray | None = None  # (T,) float32 geodesic distance to the goal, metres; None in episodes of
    # checkpoints older than the distance head (their distance loss is skipped)


class DemoEpisodes:
    """Whole episodes of a demonstration collection at the model's sizes (read on demand)."""

    def __init__(self, root: str, config: ModelConfig, task_version: str = "1", holdout: int = 0):
        self.config = config
        self.data = open_demos(root, config.resolution, config.sketch_size, rgb=config.use_rgb,
                               task_version=task_version)  # fmt: skip
        steps = [e["steps"] for e in self.data.episodes()]
        self.offsets = np.concatenate([[0], np.cumsum(steps)])
        total = len(self.offsets) - 1
        if not 0 <= holdout < total:
            raise InvalidArgument(f"--holdout-episodes {holdout}: the demonstrations in {root} have {total} "
                                  "episodes; hold out fewer, so that some remain to train on")  # fmt: skip
        self.trainable = total - holdout
        """Episodes ``0 .. trainable - 1`` are drawn for training; the rest are the held-out set."""

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def held_out(self) -> range:
        """Indices of the held-out episodes (the last ``holdout``)."""
        return range(self.trainable, len(self))

    def __getitem__(self, i: int) -> ImitationEpisode:
        b = self.data.numpy_batch(np.arange(self.offsets[i], self.offsets[i + 1]))
        return ImitationEpisode(
            depth_mm=np.rint(b["depth"][:, 0] * 1000.0).astype(np.uint16),
            pose=b["pose"],
            action=b["action"],
            expert=b["expert_action"],
            goal=b["goal"],
            sketch={k: b[k][0] for k in sketch_keys(self.config)},  # task v2 stores a NaN heading: never read
            rgb=b.get("rgb"),
            distance=b["distance"],
        )


class DaggerEpisodes:
    """Every episode DAgger has driven (and the expert labelled) so far; a part of the checkpoint.

    The checkpoint holds each episode as its split index and the actions taken (a few kB, where the frames of 2,000
    episodes take gigabytes): the env is deterministic, so ``rebuild`` replays them to the same frames, labels and
    distances, bit for bit. A checkpoint of an older trainer holds the episodes' arrays; those load as they are."""

    def __init__(self) -> None:
        self.episodes: list[ImitationEpisode] = []
        self.records: list[tuple[int, list[int]]] = []
        """(split index, actions) of each episode, in order; empty where a checkpoint held the arrays."""
        self.pending: list[tuple[int, list[int]]] = []
        """Records loaded from a checkpoint and not yet replayed (``rebuild``)."""

    def add(self, episode: ImitationEpisode, index: int) -> None:
        self.episodes.append(episode)
        self.records.append((index, [int(a) for a in episode.action]))

    def state_dict(self) -> dict[str, Any] | list[dict[str, Any]]:
        if len(self.records) == len(self.episodes) and not self.pending:
            return {"replay": [(i, list(a)) for i, a in self.records]}
        return [vars(e) for e in self.episodes]  # arrays loaded from an older checkpoint: kept as they came

    def load_state_dict(self, state: dict[str, Any] | list[dict[str, Any]]) -> None:
        if isinstance(state, dict):
            self.episodes, self.records, self.pending = [], [], [(int(i), list(a)) for i, a in state["replay"]]
        else:  # plain dicts: a checkpoint names no class of this file
            self.episodes, self.records, self.pending = [ImitationEpisode(**e) for e in state], [], []

    def rebuild(self, slot: Slot, config: ModelConfig) -> int:
        """Replay the pending records in ``slot``'s env; returns how many episodes were replayed."""
        count = len(self.pending)
        for index, actions in self.pending:
            self.add(replay_episode(slot, index, actions, config), index)
        self.pending = []
        return count


@dataclass
class Batches:
    """Batches of ``size`` whole episodes: of the demonstrations (BC) or, given DAgger's episodes, half of each
    (all DAgger's without demonstrations)."""

    size: int
    demos: DemoEpisodes | None
    dagger: list[ImitationEpisode] | None = None

    def draw(self, rng: np.random.Generator) -> list[ImitationEpisode]:
        if self.dagger is None:
            assert self.demos is not None
            return [self.demos[int(i)] for i in rng.integers(0, self.demos.trainable, size=self.size)]
        half = self.size // 2 if self.demos is not None else 0
        picks = rng.integers(0, len(self.dagger), size=self.size - half)
        # A whole batch of demonstration indices is drawn and cut to half: the draws the shipped models were made with
        demos = ([self.demos[int(i)] for i in rng.integers(0, self.demos.trainable, size=self.size)[:half]]
                 if half else [])  # fmt: skip
        return demos + [self.dagger[int(i)] for i in picks]


def episode_maps(ep: ImitationEpisode, config: MapConfig) -> np.ndarray:
    """(T, 2, M, M) bool: the exploration map after each step's frame, as the agent builds it."""
    m = ExplorationMap(config)
    depth = ep.depth_mm.astype(np.float32) / 1000.0
    out = np.empty((len(depth), 2, config.size, config.size), dtype=bool)
    for t in range(len(depth)):
        m.update(depth[t], ep.pose[t])
        out[t, 0], out[t, 1] = m.obstacles, m.explored
    return out


@dataclass
class ImitationOutputs:
    """The network's outputs over a batch of whole episodes, one row per step (episode after episode)."""

    logits: torch.Tensor  # (N, 4)
    labels: torch.Tensor  # (N,) the expert's actions
    goal: torch.Tensor | None  # (N, 2) DAGP's goal, start frame; None without DAGP
    true_goal: torch.Tensor  # (N, 2)
    distance: torch.Tensor | None  # (N,) the distance head's metres; None without the head
    true_distance: torch.Tensor | None  # (N,) geodesic metres (NaN where unknown); None if no episode recorded it
    step: torch.Tensor  # (N,) the step's index in its episode


def imitation_forward(net: SkeNavigatorNet, episodes: list[ImitationEpisode]) -> ImitationOutputs:
    """Whole episodes through the encoders, DAGP and the GRU, as the agent plays them step by step."""
    config = net.config
    lengths = [len(e.depth_mm) for e in episodes]
    horizon, batch = max(lengths), len(episodes)
    code = net.encode_sketch(
        {k: torch.from_numpy(np.stack([e.sketch[k] for e in episodes])) for k in episodes[0].sketch}
    )
    which = torch.cat([torch.full((n,), i) for i, n in enumerate(lengths)])
    obs = {
        "depth": torch.from_numpy(np.concatenate([e.depth_mm for e in episodes]).astype(np.float32) / 1000.0)[:, None],
        "pose": torch.from_numpy(np.concatenate([e.pose for e in episodes])),
    }
    if config.use_rgb:
        obs["rgb"] = torch.from_numpy(np.concatenate([e.rgb for e in episodes]))
    if config.use_map:
        obs["map"] = torch.from_numpy(np.concatenate([episode_maps(e, map_config(config)) for e in episodes]))
    prev = torch.from_numpy(np.concatenate([np.concatenate([[START_ACTION], e.action[:-1]]) for e in episodes]))
    inputs, goal = net.step_inputs(obs, {k: v[which] for k, v in code.items()}, prev.long())
    # Scatter the flat steps into (T, B, width), padded; every episode starts at t = 0.
    t_index = torch.cat([torch.arange(n) for n in lengths])
    padded = inputs.new_zeros(horizon, batch, inputs.shape[1])
    padded[t_index, which] = inputs
    starts = torch.zeros(horizon, batch)
    starts[0] = 1.0
    heads = net.heads(padded, net.initial_state(batch), starts)
    true_distance = None
    if any(e.distance is not None for e in episodes):
        true_distance = torch.from_numpy(np.concatenate([
            e.distance if e.distance is not None else np.full(len(e.pose), np.nan) for e in episodes
        ]).astype(np.float32))  # fmt: skip
    return ImitationOutputs(
        logits=heads.logits[t_index, which],
        labels=torch.from_numpy(np.concatenate([e.expert for e in episodes])).long(),
        goal=goal,
        true_goal=torch.from_numpy(np.concatenate([e.goal for e in episodes])),
        distance=None if heads.distance is None else heads.distance[t_index, which],
        true_distance=true_distance,
        step=t_index,
    )


def imitation_loss(net: SkeNavigatorNet, episodes: list[ImitationEpisode], goal_coef: float, stop_weight: float = 1.0,
                   distance_coef: float = 1.0):  # fmt: skip
    """Cross-entropy against the expert's labels plus the goal loss and, with the distance head, the distance loss
    (over the episodes that recorded the distance), over whole episodes through the GRU."""
    out = imitation_forward(net, episodes)
    weight = torch.tensor([stop_weight, 1.0, 1.0, 1.0]) if stop_weight != 1.0 else None
    ce = F.cross_entropy(out.logits, out.labels, weight=weight)
    accuracy = (out.logits.argmax(1) == out.labels).float().mean()
    loss = ce
    g_loss = torch.zeros(())
    if out.goal is not None:
        g_loss = goal_loss(out.goal, out.true_goal, metres=net.config.goal_loss_metres)
        loss = ce + goal_coef * g_loss
    stats = {"ce": ce.item(), "goal_loss": g_loss.item(), "accuracy": accuracy.item()}
    if out.distance is not None:
        d_loss = torch.zeros(())
        if out.true_distance is not None:
            true = out.true_distance
            mask = torch.isfinite(true).float()
            d_loss = distance_loss(out.distance, true.nan_to_num(nan=0.0, posinf=0.0), mask)
            loss = loss + distance_coef * d_loss
        stats["distance_loss"] = d_loss.item()
    return loss, stats


HOLDOUT_FIELDS = ["holdout_accuracy", "holdout_move_accuracy", "holdout_stop_recall", "holdout_goal_error_0",
                  "holdout_goal_error_25", "holdout_goal_error_50", "holdout_goal_error_mean",
                  "holdout_distance_error"]  # fmt: skip
"""The held-out columns of ``log.csv`` (filled in the rows of the updates after which the held-out set was
evaluated): action accuracy over every step (argmax against the expert), over the move steps only, the share of the
expert's STOP steps the argmax calls STOP, DAGP's mean goal error (metres) at steps 0, 25 and 50 (over the episodes
that long) and over every step, and the distance head's mean absolute error (metres)."""


def evaluation_outputs(
    net: SkeNavigatorNet, episodes: list[ImitationEpisode], chunk: int = 16
) -> list[ImitationOutputs]:
    """``imitation_forward`` over ``episodes`` in chunks of ``chunk`` episodes, in eval mode, no gradients."""
    was_training = net.training
    net.eval()
    with torch.no_grad():
        parts = [imitation_forward(net, episodes[i : i + chunk]) for i in range(0, len(episodes), chunk)]
    net.train(was_training)
    return parts


def holdout_metrics(net: SkeNavigatorNet, episodes: list[ImitationEpisode], chunk: int = 16) -> dict[str, float]:
    """The ``HOLDOUT_FIELDS`` of ``net`` on ``episodes`` (in chunks of ``chunk`` episodes, no gradients)."""
    parts = evaluation_outputs(net, episodes, chunk)
    logits = torch.cat([p.logits for p in parts])
    labels = torch.cat([p.labels for p in parts])
    step = torch.cat([p.step for p in parts])
    right = logits.argmax(1) == labels
    stop = labels == 0
    row: dict[str, float] = {
        "holdout_accuracy": right.float().mean().item(),
        "holdout_move_accuracy": right[~stop].float().mean().item(),
        "holdout_stop_recall": right[stop].float().mean().item() if stop.any() else float("nan"),
    }
    if parts[0].goal is not None:
        error = torch.cat([(p.goal - p.true_goal).norm(dim=-1) for p in parts])
        for t in (0, 25, 50):
            at = step == t
            row[f"holdout_goal_error_{t}"] = error[at].mean().item() if at.any() else float("nan")
        row["holdout_goal_error_mean"] = error.mean().item()
    if parts[0].distance is not None and all(p.true_distance is not None for p in parts):
        predicted = torch.cat([p.distance for p in parts])
        true = torch.cat([p.true_distance for p in parts])
        known = torch.isfinite(true)
        row["holdout_distance_error"] = (predicted[known] - true[known]).abs().mean().item()
    return row


class HeldOut:
    """The held-out demonstration episodes, loaded once, and when to evaluate them."""

    def __init__(self, demos: DemoEpisodes | None, every: int):
        self.episodes = [demos[i] for i in demos.held_out()] if demos is not None else []
        self.every = every

    def due(self, phase_update: int, updates: int) -> bool:
        return bool(self.episodes) and (phase_update % self.every == 0 or phase_update == updates)

    def evaluate(self, net: SkeNavigatorNet) -> dict[str, float]:
        row = holdout_metrics(net, self.episodes)
        shown = "  ".join(f"{k.removeprefix('holdout_')} {v:.3f}" for k, v in row.items())
        print(f"held out ({len(self.episodes)} episodes): {shown}", flush=True)
        return row


# -- the env side -------------------------------------------------------------------------------------------------


def make_env(args: Args, config: ModelConfig):
    """A training env: the run's env settings, with the model's sensors."""
    from skena_bench.env import SkeNaEnv

    sensors = {"resolution": config.resolution, "sketch_size": config.sketch_size, "rgb": config.use_rgb}
    return SkeNaEnv(env_spec=args.env_spec(**sensors))


class Slot:
    """One env and the agent's state in its current episode (map, previous action, actions since reset)."""

    def __init__(self, env, config: ModelConfig):
        self.env = env
        self.map = ExplorationMap(map_config(config))
        self.index = -1
        self.actions: list[int] = []
        self.obs: dict[str, np.ndarray] = {}
        self.info: dict[str, Any] = {}

    def reset(self, index: int) -> None:
        self.index = index
        self.actions = []
        self.obs, self.info = self.env.reset(seed=index, options={"episode_index": index})
        self.map.reset()
        self.map.update(self.obs["depth"], self.obs["pose"])

    def step(self, action: int):
        self.actions.append(int(action))
        self.obs, reward, terminated, truncated, self.info = self.env.step(int(action))
        if not (terminated or truncated):
            self.map.update(self.obs["depth"], self.obs["pose"])
        return reward, terminated or truncated

    def replay(self, index: int, actions: list[int]) -> None:
        """Restore a checkpointed episode: reset it and take the same actions again (the env is deterministic)."""
        self.reset(index)
        for a in actions:
            self.step(a)

    @property
    def prev_action(self) -> int:
        return self.actions[-1] if self.actions else START_ACTION


def episode_indices(rng: np.random.Generator, count: int, train_size: int) -> list[int]:
    return [int(i) for i in rng.integers(0, train_size, size=count)]


def train_size(env) -> int:
    """Episodes in the train split (indices are drawn from all of them)."""
    return int(env.dataset.manifest.splits["train"].episodes)


def rollout_action(logits: torch.Tensor, distance: torch.Tensor | None, stop_distance: float):
    """The actions a rollout takes from ``logits`` (B, 4): (actions (B,), their log-probabilities (B,), and which
    steps the policy chose (B,) float, 1 where it did).

    Without the distance head (``distance`` None) every action is sampled from the whole policy. With it, as the
    agent plays: STOP where the predicted distance (B,) is at most ``stop_distance`` (decided, not sampled: log
    probability 0, not the policy's), else a move sampled from the three moves' probabilities. The moves are drawn
    for every row either way, so the generator's draws do not depend on which rows stop."""
    if distance is None:
        dist = torch.distributions.Categorical(logits=logits)
        action = dist.sample()
        return action, dist.log_prob(action), torch.ones(len(action))
    moves = torch.distributions.Categorical(logits=logits[:, 1:])
    move = moves.sample()
    stop = distance <= stop_distance
    action = torch.where(stop, torch.zeros_like(move), move + 1)
    logprob = torch.where(stop, torch.zeros(()), moves.log_prob(move))
    return action, logprob, (~stop).float()


class EpisodeRows:
    """The arrays of an ``ImitationEpisode`` as the steps come: each step's observation and labels before its
    action."""

    def __init__(self, slot: Slot, config: ModelConfig):
        self.config = config
        self.sketch = {k: v[0].numpy() for k, v in sketch_tensors(slot.obs, config).items()}
        self.rows: dict[str, list] = {k: [] for k in ("depth", "pose", "action", "expert", "goal", "rgb", "distance")}

    def add(self, slot: Slot, action: int) -> None:
        rows = self.rows
        rows["depth"].append(slot.obs["depth"][..., 0])
        rows["pose"].append(slot.obs["pose"])
        rows["expert"].append(int(slot.info["expert_action"]))
        rows["goal"].append(slot.info["goal"])
        rows["distance"].append(slot.info["distance_to_goal"])  # the env's geodesic distance, metres
        if self.config.use_rgb:
            rows["rgb"].append(slot.obs["rgb"].transpose(2, 0, 1))
        rows["action"].append(action)

    def episode(self) -> ImitationEpisode:
        rows = self.rows
        return ImitationEpisode(
            depth_mm=np.rint(np.stack(rows["depth"]) * 1000.0).astype(np.uint16),
            pose=np.stack(rows["pose"]).astype(np.float32),
            action=np.asarray(rows["action"], dtype=np.int64),
            expert=np.asarray(rows["expert"], dtype=np.int64),
            goal=np.stack(rows["goal"]).astype(np.float32),
            sketch=self.sketch,
            rgb=np.stack(rows["rgb"]) if self.config.use_rgb else None,
            distance=np.asarray(rows["distance"], dtype=np.float32),
        )


def dagger_episode(net: SkeNavigatorNet, slot: Slot, index: int, beta: float, rng: np.random.Generator, args: Args):
    """One episode driven by the policy (the expert's action with probability ``beta``), labelled by the expert."""
    config = net.config
    slot.reset(index)
    code = net.encode_sketch(sketch_tensors(slot.obs, config))
    rows = EpisodeRows(slot, config)
    state = net.initial_state(1)
    for t in range(args.dagger_max_steps):
        inputs, _ = net.step_inputs(
            step_tensors([slot.obs], [slot.map], config), code, torch.tensor([slot.prev_action])
        )
        heads = net.heads(inputs[None], state, torch.tensor([[1.0 if t == 0 else 0.0]]))
        state = heads.state
        expert = int(slot.info["expert_action"])
        distance = None if heads.distance is None else heads.distance[0]
        policy = int(rollout_action(heads.logits[0], distance, args.rollout_stop_distance)[0][0])
        action = expert if rng.random() < beta else policy
        rows.add(slot, action)
        _, done = slot.step(action)
        if done:
            break
    return rows.episode(), slot.env.measure.result()


def replay_episode(slot: Slot, index: int, actions: list[int], config: ModelConfig) -> ImitationEpisode:
    """The ``ImitationEpisode`` of episode ``index`` played with ``actions`` (a DAgger episode of a checkpoint)."""
    slot.reset(index)
    rows = EpisodeRows(slot, config)
    for action in actions:
        rows.add(slot, action)
        slot.step(action)
    return rows.episode()


class RolloutEnvs:
    """PPO's envs between two rollouts: each env's episode (a ``Slot``), the GRU's state, which step starts an
    episode, and every finished episode's (success, SPL); a part of the checkpoint, restored by replaying."""

    def __init__(self, args: Args, net: SkeNavigatorNet):
        self.slots = [Slot(make_env(args, net.config), net.config) for _ in range(args.num_envs)]
        self.train_size = train_size(self.slots[0].env)
        self.hidden = net.initial_state(args.num_envs)
        self.starts = torch.ones(args.num_envs)
        self.ended: list[tuple[float, float]] = []

    def start(self, rng: np.random.Generator) -> None:
        """Every env's first episode."""
        for slot, index in zip(self.slots, episode_indices(rng, len(self.slots), self.train_size)):
            slot.reset(index)

    def state_dict(self) -> dict[str, Any]:
        return {
            "episodes": [(s.index, list(s.actions)) for s in self.slots],
            "hidden": self.hidden,
            "starts": self.starts,
            "ended": self.ended,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for slot, (index, actions) in zip(self.slots, state["episodes"]):
            slot.replay(index, actions)
        self.hidden, self.starts, self.ended = state["hidden"], state["starts"], state["ended"]

    def __enter__(self) -> RolloutEnvs:
        return self

    def __exit__(self, *exc: object) -> None:
        for slot in self.slots:
            slot.env.close()


# -- the log and the curve -------------------------------------------------------------------------------------------

LOG_FIELDS = ["phase", "update", "env_steps", "samples", "wall_s", "lr", "loss", "ce", "goal_loss", "accuracy",
              "policy_loss", "value_loss", "entropy", "episodes", "success", "spl", "mean_reward",
              "distance_loss", *HOLDOUT_FIELDS]  # fmt: skip
"""The columns of ``log.csv``: one row per update (phase, counters, losses, episode stats); ``distance_loss`` is
empty for a model without the distance head, the held-out columns except where the held-out set was evaluated."""


def plot_curve(rows: list[dict[str, Any]], path: Path) -> None:
    """The training curve: imitation accuracy and goal loss per update, PPO success rate and reward."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 3.6))
    imitation = [r for r in rows if r["phase"] in ("bc", "dagger")]
    ppo = [r for r in rows if r["phase"] == "ppo"]
    if imitation:
        x = [int(r["update"]) for r in imitation]
        axes[0].plot(x, [float(r["accuracy"]) for r in imitation], lw=0.8, label="action accuracy (batch)")
        axes[0].set_xlabel("update (BC, then DAgger)")
        axes[0].set_title("imitation: agreement with the expert")
        goal = [float(r["goal_loss"]) for r in imitation]
        distance = [float(r["distance_loss"]) for r in imitation if r.get("distance_loss") not in ("", None)]
        if any(g > 0 for g in goal):
            axes[1].plot(x, goal, lw=0.8, color="C1", label="DAGP goal loss")
            axes[1].set_yscale("log")
            axes[1].set_title("DAGP goal loss ((m / 10)^2; task v2: Huber, m)")
        else:
            axes[1].set_title("DAGP goal loss: no DAGP in this variant")
        if len(distance) == len(x) and any(d > 0 for d in distance):
            axes[1].plot(x, distance, lw=0.8, color="C2", label="distance loss (L1, log(1 + m))")
            axes[1].set_yscale("log")
            axes[1].legend(fontsize=8)
        axes[1].set_xlabel("update")
        held = [r for r in imitation if r.get("holdout_accuracy") not in ("", None)]
        if held:
            hx = [int(r["update"]) for r in held]
            axes[0].plot(hx, [float(r["holdout_accuracy"]) for r in held], "s-", ms=3, color="k",
                         label="action accuracy (held-out episodes)")  # fmt: skip
            if held[0].get("holdout_goal_error_0") not in ("", None):
                axes[1].plot(hx, [float(r["holdout_goal_error_0"]) for r in held], "s-", ms=3, color="C4",
                             label="held-out DAGP goal error at step 0 (m)")  # fmt: skip
                axes[1].plot(hx, [float(r["holdout_goal_error_mean"]) for r in held], "^-", ms=3, color="C5",
                             label="held-out DAGP goal error, every step (m)")  # fmt: skip
                axes[1].legend(fontsize=8)
        dagger = [r for r in imitation if r["phase"] == "dagger" and r.get("episodes") not in ("", None)]
        if dagger:
            axes[0].plot([int(r["update"]) for r in dagger], [float(r["success"]) for r in dagger], "o-",
                         color="C3", label="DAgger episodes (expert mixed in): success")  # fmt: skip
        axes[0].legend(fontsize=8)
    if ppo:
        x = [int(r["env_steps"]) for r in ppo]
        axes[2].plot(x, [float(r["success"] or 0) for r in ppo], label="success (last 100 train episodes)")
        axes[2].plot(x, [float(r["spl"] or 0) for r in ppo], label="SPL")
        axes[2].set_xlabel("env steps (DAgger, then PPO)")
        axes[2].set_title("PPO on the train split")
        axes[2].legend(fontsize=8)
    else:
        axes[2].set_title("PPO: not run")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- the run: train, then its three phases in order ------------------------------------------------------------------


@dataclass
class SkeNavigatorProgress(Progress):
    """How far a run is: its phase, the updates in it, the env steps, and where DAgger stands."""

    phase: str = "bc"
    """bc, dagger, ppo, then done."""
    phase_update: int = 0
    """Updates so far in the phase (in DAgger: in the round's training)."""
    env_steps: int = 0
    """Env steps so far (DAgger's and PPO's)."""
    dagger_round: int = 0
    """DAgger rounds finished."""
    dagger_collected: bool = False
    """Whether this DAgger round has driven its episodes (its training is next)."""
    last_dagger: dict[str, Any] = field(default_factory=dict)
    """The last DAgger collection's episodes, success and SPL (logged with its round's first update)."""


def train(args: Args) -> Path:
    """Train as ``args`` say (resuming with ``--resume``); writes the run's files and returns its model.pt."""
    run = Run(args, SkeNavigatorProgress(), LOG_FIELDS)
    progress = run.progress
    config = model_config(args)
    net = SkeNavigatorNet(config)
    demos = DemoEpisodes(args.demos, config, str(args.task_version), args.holdout_episodes) if args.demos else None
    held_out = HeldOut(demos if args.holdout_episodes else None, args.holdout_every)
    dagger_episodes = DaggerEpisodes()
    run.resume(model=net, dagger_episodes=dagger_episodes)
    if dagger_episodes.pending:
        with make_env(args, config) as env:
            started = time.monotonic()
            replayed = dagger_episodes.rebuild(Slot(env, config), config)
            print(f"replayed the checkpoint's {replayed} DAgger episodes in {time.monotonic() - started:.0f} s")
    print(f"SkeNavigator variant {args.variant}, task v{args.task_version}: {parameter_count(net):,} parameters; "
          f"{progress.phase} update "
          f"{progress.phase_update} ({progress.update} in all)", flush=True)  # fmt: skip

    if progress.phase == "bc":
        if args.bc_updates:
            behaviour_cloning(run, net, args, Batches(args.bc_episodes, demos), args.bc_updates, "bc", held_out)
        progress.phase, progress.phase_update = "dagger", 0
        run.save()
    if progress.phase == "dagger":
        if args.dagger_rounds:
            dagger(run, net, args, demos, dagger_episodes, held_out)
        progress.phase, progress.phase_update = "ppo", 0
        run.save()
    if progress.phase == "ppo":
        if args.total_steps:
            ppo(run, net, args)
        progress.phase = "done"
        run.save()

    meta = {"variant": args.variant, "task_version": args.task_version, "seed": args.seed, "updates": progress.update,
            "env_steps": progress.env_steps, "samples": progress.samples, "wall_s": round(run.elapsed(), 1),
            "args": args.saved()}  # fmt: skip
    model_path = run.write_model(config.to_dict(), net.state_dict(), meta, meta)
    plot_curve(run.log.rows, run.out / "curve.png")
    print(f"wrote {model_path} ({meta['updates']} updates, {meta['env_steps']} env steps, {meta['wall_s']:.0f} s)")
    return model_path


def behaviour_cloning(run: Run[SkeNavigatorProgress], net: SkeNavigatorNet, args: Args, batches: Batches,
                      updates: int, phase: str, held_out: HeldOut,
                      first_row: dict[str, Any] | None = None) -> None:  # fmt: skip
    """Phase 1, and the training of each DAgger round: ``updates`` updates of the imitation loss on batches of whole
    episodes, AdamW with its learning rate cosine-decayed to a tenth. ``first_row`` joins the first update's row;
    the held-out set's metrics join the rows of the updates where it is due."""
    progress = run.progress
    optimizer = torch.optim.AdamW(net.parameters(), lr=args.bc_lr, weight_decay=args.weight_decay)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda u: 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(u / max(updates, 1), 1)))
    )
    run.track(optimizer=optimizer, schedule=schedule)
    while progress.phase_update < updates:
        batch = batches.draw(run.rng)
        loss, stats = imitation_loss(net, batch, args.goal_coef, args.stop_weight, args.distance_coef)
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), args.max_grad_norm * 10)
        optimizer.step()
        schedule.step()
        progress.phase_update += 1
        progress.update += 1
        progress.samples += sum(len(e.depth_mm) for e in batch)
        first = first_row if first_row and progress.phase_update == 1 else {}
        if held_out.due(progress.phase_update, updates):
            first = {**first, **held_out.evaluate(net)}
        run.log.add(phase=phase, update=progress.update, env_steps=progress.env_steps, samples=progress.samples,
                    wall_s=round(run.elapsed(), 1), lr=optimizer.param_groups[0]["lr"], loss=loss.item(), **stats,
                    **first)  # fmt: skip
        if progress.phase_update % 50 == 0:
            distance = f"distance {stats['distance_loss']:.4f}  " if "distance_loss" in stats else ""
            print(f"{phase} {progress.phase_update}/{updates}  ce {stats['ce']:.3f}  acc {stats['accuracy']:.3f}  "
                  f"goal {stats['goal_loss']:.4f}  {distance}{run.elapsed():.0f}s", flush=True)  # fmt: skip
        run.tick()
    run.untrack("optimizer", "schedule")


def dagger(run: Run[SkeNavigatorProgress], net: SkeNavigatorNet, args: Args, demos: DemoEpisodes | None,
           aggregate: DaggerEpisodes, held_out: HeldOut) -> None:  # fmt: skip
    """Phase 2: each round, the policy drives ``dagger_episodes`` episodes (the expert's action taken with
    probability ``beta``, halved every round), the expert labels every step, and BC trains on the demonstrations
    and every DAgger episode so far."""
    progress = run.progress
    with make_env(args, net.config) as env:
        while progress.dagger_round < args.dagger_rounds:
            r = progress.dagger_round
            if not progress.dagger_collected:
                slot, beta, results = Slot(env, net.config), args.dagger_beta * 0.5**r, []
                net.eval()
                with torch.no_grad():
                    for index in episode_indices(run.rng, args.dagger_episodes, train_size(env)):
                        episode, result = dagger_episode(net, slot, index, beta, run.rng, args)
                        aggregate.add(episode, index)
                        results.append(result)
                        progress.env_steps += len(episode.depth_mm)
                net.train()
                success = float(np.mean([x["success"] for x in results]))
                spl = float(np.mean([x["spl"] for x in results]))
                print(f"dagger round {r + 1}/{args.dagger_rounds}: beta {beta:.3f}  success {success:.3f}  "
                      f"SPL {spl:.3f}  ({len(aggregate.episodes)} DAgger episodes)", flush=True)  # fmt: skip
                progress.dagger_collected, progress.phase_update = True, 0
                progress.last_dagger = {"episodes": len(results), "success": success, "spl": spl}
                run.save()
            batches = Batches(args.bc_episodes, demos, aggregate.episodes)
            behaviour_cloning(run, net, args, batches, args.dagger_updates, "dagger", held_out, progress.last_dagger)
            progress.dagger_round, progress.dagger_collected, progress.phase_update = r + 1, False, 0
            run.save()


def ppo(run: Run[SkeNavigatorProgress], net: SkeNavigatorNet, args: Args) -> None:
    """Phase 3: PPO with the GRU and DAGP's goal loss, CleanRL-style: collect a rollout, then update on whole
    sequences."""
    progress, config = run.progress, net.config
    n, steps = args.num_envs, args.rollout
    num_updates = max(1, args.total_steps // (n * steps))
    optimizer = torch.optim.AdamW(net.parameters(), lr=args.lr, eps=1e-5, weight_decay=args.weight_decay)
    with RolloutEnvs(args, net) as envs:
        if not run.track(optimizer=optimizer, envs=envs):  # a resume inside PPO replays the envs' episodes
            envs.start(run.rng)
        slots = envs.slots
        while progress.phase_update < num_updates:
            update = progress.phase_update + 1
            frac = 1.0 - (update - 1.0) / num_updates
            lr_now, clip_now = frac * args.lr, frac * args.clip
            for group in optimizer.param_groups:
                group["lr"] = lr_now
            # -- rollout ------------------------------------------------------------------------------------------
            sketches: dict[int, dict[str, torch.Tensor]] = {}
            uid_of = [0] * n
            for e, slot in enumerate(slots):
                uid_of[e] = len(sketches)
                sketches[uid_of[e]] = sketch_tensors(slot.obs, config)
            net.eval()
            with torch.no_grad():
                codes = [net.encode_sketch(sketches[uid_of[e]]) for e in range(n)]
            buf: dict[str, list] = {k: [] for k in ("obs", "uid", "prev", "start", "action", "logprob", "value",
                                                    "reward", "done", "goal", "distance", "chosen")}  # fmt: skip
            initial_hidden = envs.hidden.clone()
            rewards_sum = 0.0
            with torch.no_grad():
                for _ in range(steps):
                    obs = step_tensors([s.obs for s in slots], [s.map for s in slots], config)
                    prev = torch.tensor([s.prev_action for s in slots])
                    inputs, _ = net.step_inputs(obs, stack_codes(codes), prev)
                    heads = net.heads(inputs[None], envs.hidden, envs.starts[None])
                    value, envs.hidden = heads.values, heads.state
                    predicted = None if heads.distance is None else heads.distance[0]
                    action, logprob, chosen = rollout_action(heads.logits[0], predicted, args.rollout_stop_distance)
                    buf["obs"].append(obs)
                    buf["uid"].append(torch.tensor(uid_of))
                    buf["prev"].append(prev)
                    buf["start"].append(envs.starts.clone())
                    buf["action"].append(action)
                    buf["logprob"].append(logprob)
                    buf["chosen"].append(chosen)
                    buf["value"].append(value[0])
                    buf["goal"].append(torch.from_numpy(np.stack([s.info["goal"] for s in slots])))
                    # the distance head's label: the env's geodesic distance to the goal of the state observed
                    buf["distance"].append(torch.tensor([float(s.info["distance_to_goal"]) for s in slots]))
                    reward_now, done_now = torch.zeros(n), torch.zeros(n)
                    for e, slot in enumerate(slots):
                        reward, done = slot.step(int(action[e]))
                        reward_now[e], done_now[e] = reward, float(done)
                        if done:
                            result = slot.env.measure.result()
                            envs.ended.append((float(result["success"]), float(result["spl"])))
                            slot.reset(episode_indices(run.rng, 1, envs.train_size)[0])
                            uid_of[e] = len(sketches)
                            sketches[uid_of[e]] = sketch_tensors(slot.obs, config)
                            codes[e] = net.encode_sketch(sketches[uid_of[e]])
                    rewards_sum += float(reward_now.sum())
                    buf["reward"].append(reward_now)
                    buf["done"].append(done_now)
                    envs.starts = done_now
                    progress.env_steps += n
                obs = step_tensors([s.obs for s in slots], [s.map for s in slots], config)
                inputs, _ = net.step_inputs(obs, stack_codes(codes), torch.tensor([s.prev_action for s in slots]))
                _, next_value, _ = net.recurrent(inputs[None], envs.hidden, envs.starts[None])
                next_value = next_value[0]
            # -- GAE (a step's "done" ends its episode: the next value does not count) -----------------------------
            rewards, dones, values = (torch.stack(buf[k]) for k in ("reward", "done", "value"))
            advantages = torch.zeros_like(rewards)
            last = torch.zeros(n)
            for t in reversed(range(steps)):
                nxt = next_value if t == steps - 1 else values[t + 1]
                nonterminal = 1.0 - dones[t]
                delta = rewards[t] + args.gamma * nxt * nonterminal - values[t]
                last = delta + args.gamma * args.gae_lambda * nonterminal * last
                advantages[t] = last
            returns = advantages + values
            # -- update on whole sequences, minibatches split by env ----------------------------------------------
            net.train()
            old_logprob, actions = torch.stack(buf["logprob"]), torch.stack(buf["action"])
            step_starts, uids, prevs = torch.stack(buf["start"]), torch.stack(buf["uid"]), torch.stack(buf["prev"])
            goals, distances, chosen_all = (torch.stack(buf[k]) for k in ("goal", "distance", "chosen"))
            obs_all = {k: torch.stack([o[k] for o in buf["obs"]]) for k in buf["obs"][0]}  # (T, n, ...)
            envs_per_batch = n // args.minibatches
            stats: dict[str, list[float]] = {"policy_loss": [], "value_loss": [], "entropy": [], "goal_loss": []}
            if config.distance_head:
                stats["distance_loss"] = []
            for _ in range(args.epochs):
                order = torch.randperm(n)
                for mb in range(args.minibatches):
                    batch_envs = order[mb * envs_per_batch : (mb + 1) * envs_per_batch]
                    flat_uid = uids[:, batch_envs].reshape(-1)
                    unique, inverse = torch.unique(flat_uid, return_inverse=True)
                    code = net.encode_sketch(stack_codes([sketches[int(u)] for u in unique]))
                    obs_mb = {k: v[:, batch_envs].reshape(-1, *v.shape[2:]) for k, v in obs_all.items()}
                    inputs, goal = net.step_inputs(obs_mb, {k: v[inverse] for k, v in code.items()},
                                                   prevs[:, batch_envs].reshape(-1))  # fmt: skip
                    logits, value, _, distance = net.heads(
                        inputs.reshape(steps, len(batch_envs), -1), initial_hidden[:, batch_envs],
                        step_starts[:, batch_envs],
                    )  # fmt: skip
                    taken = actions[:, batch_envs]
                    if distance is None:
                        dist = torch.distributions.Categorical(logits=logits)
                        logprob = dist.log_prob(taken)
                    else:  # the moves' policy; the distance head's STOPs are not the policy's (rollout_action)
                        dist = torch.distributions.Categorical(logits=logits[..., 1:])
                        logprob = dist.log_prob((taken - 1).clamp(min=0))
                    chosen = chosen_all[:, batch_envs]
                    ratio = (logprob - old_logprob[:, batch_envs]).exp()
                    adv = advantages[:, batch_envs]
                    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                    clipped = torch.max(-adv * ratio, -adv * ratio.clamp(1 - clip_now, 1 + clip_now))
                    pg_loss = (clipped * chosen).sum() / chosen.sum().clamp(min=1.0)
                    v_loss = 0.5 * (value - returns[:, batch_envs]).pow(2).mean()
                    entropy = (dist.entropy() * chosen).sum() / chosen.sum().clamp(min=1.0)
                    g_loss = (goal_loss(goal, goals[:, batch_envs].reshape(-1, 2), metres=config.goal_loss_metres)
                              if goal is not None else torch.zeros(()))  # fmt: skip
                    d_loss = torch.zeros(())
                    if distance is not None:
                        true = distances[:, batch_envs]
                        d_loss = distance_loss(distance, true.nan_to_num(posinf=0.0), torch.isfinite(true).float())
                    actor_on = 0.0 if update <= args.critic_warmup else 1.0
                    loss = (
                        actor_on * (pg_loss - args.entropy_coef * entropy)
                        + args.value_coef * v_loss
                        + args.goal_coef * g_loss
                        + args.distance_coef * d_loss
                    )
                    optimizer.zero_grad()
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(net.parameters(), args.max_grad_norm)
                    optimizer.step()
                    for k, v in (("policy_loss", pg_loss), ("value_loss", v_loss), ("entropy", entropy),
                                 ("goal_loss", g_loss), ("distance_loss", d_loss)):  # fmt: skip
                        if k in stats:
                            stats[k].append(v.item())
            progress.phase_update = update
            progress.update += 1
            recent = envs.ended[-100:]
            row = {"phase": "ppo", "update": progress.update, "env_steps": progress.env_steps,
                   "samples": progress.samples, "wall_s": round(run.elapsed(), 1), "lr": lr_now,
                   "episodes": len(envs.ended), "success": float(np.mean([s for s, _ in recent])) if recent else "",
                   "spl": float(np.mean([p for _, p in recent])) if recent else "",
                   "mean_reward": rewards_sum / (n * steps),
                   **{k: float(np.mean(v)) for k, v in stats.items()}}  # fmt: skip
            run.log.add(**row)
            print(f"ppo {update}/{num_updates}  steps {progress.env_steps}  success(100) {row['success']}  "
                  f"reward/step {row['mean_reward']:.3f}  {run.elapsed():.0f}s", flush=True)  # fmt: skip
            run.tick()
    run.untrack("optimizer", "envs")


def main(argv: list[str] | None = None) -> int:
    return cli_main(__doc__.split("\n")[0], Args, train, argv, skip=NOT_OPTIONS, variant={"choices": list(VARIANTS)})


if __name__ == "__main__":
    raise SystemExit(main())
