"""Train SkeNavigator (or one of its ablations): behaviour cloning, DAgger, then PPO with DAGP's goal loss.

    python -m skena_baselines.skenavigator.train --out runs/skenavigator --variant full \\
        --demos DEMOS --bc-updates 3000 --dagger-rounds 4 --total-steps 200000

One file, top to bottom, in the manner of CleanRL's ``ppo_atari_lstm.py``: arguments, helpers, then the three
phases in order. Why not stable-baselines3 (or sb3-contrib's RecurrentPPO): the policy is a GRU whose input holds
DAGP's goal prediction, trained jointly with an auxiliary L2 loss against a per-step label (the true goal in the
start frame, ``info["goal"]``) that PPO's rollout buffer has no place for; the sketch is encoded once per episode,
not once per step as an SB3 features extractor must; and the exploration map is state the agent builds, not an
observation. Forcing that through SB3's buffers and policies would hide more than the ~150 lines of PPO below.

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

Resume: a checkpoint (every ``checkpoint_minutes``) holds the weights, the optimiser, every random generator,
the log so far and, in PPO, each env's episode (its index and the actions taken since its reset; the env is
deterministic, so replaying them restores the exact state, exploration map included) and the GRU's state.
``--resume`` continues a killed run exactly: the same final weights as a run never stopped.

Outputs in ``--out``: ``checkpoint.pt`` (resume state), ``model.pt`` (the weights and config an agent loads, written
at the end), ``log.csv`` (one row per update) and ``curve.png``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from skena_baselines.common import parameter_count
from skena_baselines.skenavigator.model import ModelConfig, SkeNavigatorNet, goal_loss
from skena_baselines.training import Log, cli_main, rng_state, save_atomic, set_rng_state
from torch.nn import functional as F

from skena_bench.errors import InvalidArgument, UserError
from skena_bench.nav.mapping import ExplorationMap, MapConfig

VARIANTS = {
    "depth": {"use_map": False, "use_dagp": False, "use_rgb": False},
    "rgbd": {"use_map": False, "use_dagp": False, "use_rgb": True},
    "map": {"use_map": True, "use_dagp": False, "use_rgb": False},
    "full": {"use_map": True, "use_dagp": True, "use_rgb": False},
}
"""The model of each agent: ``skenavigator-depth``, ``-rgbd``, ``-map`` and ``skenavigator`` (full)."""
START_ACTION = 4
"""The previous-action input at an episode's first step."""


@dataclass(frozen=True)
class Args:
    """Every setting of a training run (``--help`` lists them)."""

    out: str
    """Run directory: checkpoint.pt, model.pt, log.csv, curve.png."""
    variant: str = "full"
    """Model: full (depth + map + DAGP), map (depth + map), depth (depth only), rgbd (RGB-D)."""
    seed: int = 0
    """Seed of every generator (torch, numpy, episode order)."""
    demos: str | None = None
    """Expert demonstrations for BC (a `skena-bench demos collect` directory); needed when bc_updates > 0."""
    bc_updates: int = 0
    """BC updates on the demonstrations (one batch of whole episodes each)."""
    bc_episodes: int = 16
    """Episodes per BC (and DAgger) batch."""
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
    weight_decay: float = 0.01
    """AdamW weight decay (as published)."""
    max_grad_norm: float = 0.5
    """Gradient norm clip."""
    critic_warmup: int = 5
    """First PPO updates that train only the critic (and the goal loss)."""
    reward: str = "paper"
    """Reward preset of the env (paper: r_d 2.0, r_i 0.05, r_s 10)."""
    renderer: str = "fast"
    """Depth renderer of the training envs (rgbd needs tiny)."""
    checkpoint_minutes: float = 5.0
    """Write checkpoint.pt at least this often (and at the end of every phase)."""
    torch_threads: int = 1
    """torch CPU threads (1 is fastest for these small batches on a busy 2-core machine)."""
    resume: bool = False
    """Continue the run in --out from its checkpoint.pt, exactly."""
    halt_after_updates: int = 0
    """Testing aid: checkpoint and exit (as if killed) after this many updates in total (0: never)."""

    def check(self) -> None:
        if self.variant not in VARIANTS:
            raise InvalidArgument(f"--variant {self.variant!r}; choose one of {', '.join(VARIANTS)}")
        if self.bc_updates > 0 and not self.demos:
            raise InvalidArgument("--bc-updates needs --demos DIR (collect them with `skena-bench demos collect`)")
        if self.num_envs % self.minibatches:
            raise InvalidArgument(f"--num-envs {self.num_envs} is not a multiple of --minibatches {self.minibatches}")
        if self.variant == "rgbd" and self.renderer == "fast":
            raise InvalidArgument("--variant rgbd needs RGB: add --renderer tiny (the fast renderer draws depth only)")


def model_config(args: Args) -> ModelConfig:
    return ModelConfig(**VARIANTS[args.variant])


# -- observations as tensors ---------------------------------------------------------------------------------------


def map_config(config: ModelConfig) -> MapConfig:
    """The exploration map the network reads: ``map_size`` cells of ``map_cell`` metres, start at the centre."""
    return MapConfig(size=config.map_size, cell=config.map_cell)


def sketch_tensors(obs: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """An env observation's sketch part as a batch of one (the sketch channels first)."""
    return {
        "sketch": torch.from_numpy(np.ascontiguousarray(obs["sketch"].transpose(2, 0, 1)))[None],
        "sketch_start": torch.from_numpy(obs["sketch_start"])[None],
        "sketch_goal": torch.from_numpy(obs["sketch_goal"])[None],
        "sketch_heading": torch.from_numpy(obs["sketch_heading"])[None],
    }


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
    sketch: dict[str, np.ndarray]  # sketch (3, S, S) uint8, sketch_start, sketch_goal, sketch_heading
    rgb: np.ndarray | None = None  # (T, 3, H, W) uint8 with the RGB-D variant


class DemoEpisodes:
    """Whole episodes of a demonstration collection (read on demand through ``DemoDataset``)."""

    def __init__(self, root: str):
        from skena_bench.demos.store import DemoDataset

        self.data = DemoDataset(root)
        steps = [e["steps"] for e in self.data.episodes()]
        self.offsets = np.concatenate([[0], np.cumsum(steps)])

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def __getitem__(self, i: int) -> ImitationEpisode:
        b = self.data.numpy_batch(np.arange(self.offsets[i], self.offsets[i + 1]))
        return ImitationEpisode(
            depth_mm=np.rint(b["depth"][:, 0] * 1000.0).astype(np.uint16),
            pose=b["pose"],
            action=b["action"],
            expert=b["expert_action"],
            goal=b["goal"],
            sketch={k: b[k][0] for k in ("sketch", "sketch_start", "sketch_goal", "sketch_heading")},
            rgb=b.get("rgb"),
        )


def episode_maps(ep: ImitationEpisode, config: MapConfig) -> np.ndarray:
    """(T, 2, M, M) bool: the exploration map after each step's frame, as the agent builds it."""
    m = ExplorationMap(config)
    depth = ep.depth_mm.astype(np.float32) / 1000.0
    out = np.empty((len(depth), 2, config.size, config.size), dtype=bool)
    for t in range(len(depth)):
        m.update(depth[t], ep.pose[t])
        out[t, 0], out[t, 1] = m.obstacles, m.explored
    return out


def imitation_loss(net: SkeNavigatorNet, episodes: list[ImitationEpisode], goal_coef: float, stop_weight: float = 1.0):
    """Cross-entropy against the expert's labels plus the goal loss, over whole episodes through the GRU."""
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
    logits, _, _ = net.recurrent(padded, net.initial_state(batch), starts)
    labels = torch.from_numpy(np.concatenate([e.expert for e in episodes])).long()
    weight = torch.tensor([stop_weight, 1.0, 1.0, 1.0]) if stop_weight != 1.0 else None
    ce = F.cross_entropy(logits[t_index, which], labels, weight=weight)
    accuracy = (logits[t_index, which].argmax(1) == labels).float().mean()
    loss = ce
    g_loss = torch.zeros(())
    if goal is not None:
        true_goal = torch.from_numpy(np.concatenate([e.goal for e in episodes]))
        g_loss = goal_loss(goal, true_goal)
        loss = ce + goal_coef * g_loss
    return loss, {"ce": ce.item(), "goal_loss": g_loss.item(), "accuracy": accuracy.item()}


# -- the env side -------------------------------------------------------------------------------------------------


def make_env(args: Args, config: ModelConfig, expert_labels: bool = True):
    from skena_bench.env import SkeNaEnv

    return SkeNaEnv(
        split="train",
        renderer=args.renderer,
        resolution=config.resolution,
        rgb=config.use_rgb,
        sketch_size=config.sketch_size,
        reward=args.reward,
        expert_labels=expert_labels,
    )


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


def dagger_episode(net: SkeNavigatorNet, slot: Slot, index: int, beta: float, rng: np.random.Generator, args: Args):
    """One episode driven by the policy (the expert's action with probability ``beta``), labelled by the expert."""
    config = net.config
    slot.reset(index)
    code = net.encode_sketch(sketch_tensors(slot.obs))
    sketch = {k: v[0].numpy() for k, v in sketch_tensors(slot.obs).items()}
    state = net.initial_state(1)
    rows: dict[str, list] = {"depth": [], "pose": [], "action": [], "expert": [], "goal": [], "rgb": []}
    for t in range(args.dagger_max_steps):
        inputs, _ = net.step_inputs(
            step_tensors([slot.obs], [slot.map], config), code, torch.tensor([slot.prev_action])
        )
        logits, _, state = net.recurrent(inputs[None], state, torch.tensor([[1.0 if t == 0 else 0.0]]))
        expert = int(slot.info["expert_action"])
        policy = int(torch.distributions.Categorical(logits=logits[0, 0]).sample())
        action = expert if rng.random() < beta else policy
        rows["depth"].append(slot.obs["depth"][..., 0])
        rows["pose"].append(slot.obs["pose"])
        rows["expert"].append(expert)
        rows["goal"].append(slot.info["goal"])
        if config.use_rgb:
            rows["rgb"].append(slot.obs["rgb"].transpose(2, 0, 1))
        rows["action"].append(action)
        _, done = slot.step(action)
        if done:
            break
    return ImitationEpisode(
        depth_mm=np.rint(np.stack(rows["depth"]) * 1000.0).astype(np.uint16),
        pose=np.stack(rows["pose"]).astype(np.float32),
        action=np.asarray(rows["action"], dtype=np.int64),
        expert=np.asarray(rows["expert"], dtype=np.int64),
        goal=np.stack(rows["goal"]).astype(np.float32),
        sketch=sketch,
        rgb=np.stack(rows["rgb"]) if config.use_rgb else None,
    ), slot.env.measure.result()


# -- checkpoints and the log -----------------------------------------------------------------------------------------


class SkeNavigatorLog(Log):
    """``log.csv``: one row per update (phase, counters, losses, episode stats); cut back on resume."""

    FIELDS = ["phase", "update", "env_steps", "samples", "wall_s", "lr", "loss", "ce", "goal_loss", "accuracy",
              "policy_loss", "value_loss", "entropy", "episodes", "success", "spl", "mean_reward"]  # fmt: skip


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
        if any(g > 0 for g in goal):
            axes[1].plot(x, goal, lw=0.8, color="C1")
            axes[1].set_yscale("log")
            axes[1].set_title("DAGP goal loss ((m / 10)^2)")
        else:
            axes[1].set_title("DAGP goal loss: no DAGP in this variant")
        axes[1].set_xlabel("update")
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


# -- the run ---------------------------------------------------------------------------------------------------------


def train(args: Args) -> Path:
    args.check()
    out = Path(args.out)
    ckpt_path = out / "checkpoint.pt"
    if args.resume and not ckpt_path.is_file():
        raise UserError(f"--resume: no checkpoint at {ckpt_path}; start the run without --resume")
    if not args.resume and ckpt_path.exists():
        raise UserError(f"{out} already holds a run (checkpoint.pt); add --resume to continue it, or pick a new --out")
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(args.torch_threads)
    torch.manual_seed(args.seed)
    random.seed(args.seed)
    rng = np.random.default_rng(args.seed)
    config = model_config(args)
    net = SkeNavigatorNet(config)
    state: dict[str, Any] = {"phase": "bc", "update": 0, "phase_update": 0, "env_steps": 0, "samples": 0,
                             "wall_s": 0.0, "dagger_round": 0, "dagger_collected": False}  # fmt: skip
    dagger_data: list[ImitationEpisode] = []
    optimizer_state = ppo_state = None
    rows: list[dict[str, Any]] = []
    if args.resume:
        saved = torch.load(ckpt_path, weights_only=False)
        current = dataclasses.asdict(dataclasses.replace(args, resume=False, halt_after_updates=0))
        defaults = {f.name: f.default for f in dataclasses.fields(Args)}
        changed = [k for k in current if saved["args"].get(k, defaults[k]) != current[k]]  # new options: default
        if changed:
            raise UserError(f"--resume with other settings than the run in {out} ({', '.join(changed)}); "
                            "give the same arguments")  # fmt: skip
        net.load_state_dict(saved["model"])
        state, rows, dagger_data = saved["state"], saved["log"], saved["dagger_data"]
        optimizer_state, ppo_state = saved["optimizer"], saved["ppo"]
        set_rng_state(saved["rng"], rng)
        print(f"resumed {out} at {state['phase']} update {state['phase_update']} ({state['update']} in all)")
    log = SkeNavigatorLog(out / "log.csv", rows)
    started = time.monotonic() - state["wall_s"]
    last_save = time.monotonic()
    print(f"SkeNavigator variant {args.variant}: {parameter_count(net):,} parameters", flush=True)

    def checkpoint(extra_ppo: dict[str, Any] | None = None, optimizer: torch.optim.Optimizer | None = None) -> None:
        nonlocal last_save
        state["wall_s"] = time.monotonic() - started
        save_atomic({"args": dataclasses.asdict(dataclasses.replace(args, resume=False, halt_after_updates=0)),
                     "model": net.state_dict(), "state": state, "log": log.rows, "dagger_data": dagger_data,
                     "optimizer": optimizer.state_dict() if optimizer else None, "ppo": extra_ppo,
                     "rng": rng_state(rng)}, ckpt_path)  # fmt: skip
        last_save = time.monotonic()

    def save_if_due(extra_ppo: dict[str, Any] | None, optimizer) -> None:
        if time.monotonic() - last_save > args.checkpoint_minutes * 60:
            checkpoint(extra_ppo, optimizer)

    def maybe_halt(optimizer, extra_ppo=None) -> None:
        if args.halt_after_updates and state["update"] >= args.halt_after_updates:
            checkpoint(extra_ppo, optimizer)
            print(f"halted after {state['update']} updates (--halt-after-updates)", flush=True)
            sys.stdout.flush()
            os._exit(0)

    def imitation_optimizer(total: int):
        opt = torch.optim.AdamW(net.parameters(), lr=args.bc_lr, weight_decay=args.weight_decay)
        sched = torch.optim.lr_scheduler.LambdaLR(
            opt, lambda u: 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(u / max(total, 1), 1)))
        )
        return opt, sched

    def imitation_updates(source, total: int, phase: str, extra: dict[str, Any] | None = None) -> None:
        """``total`` updates of BC loss on batches drawn from ``source`` (a function of a generator -> episodes)."""
        opt, sched = imitation_optimizer(total)
        if optimizer_state is not None and state["phase_update"] > 0:
            opt.load_state_dict(optimizer_state["opt"])
            sched.load_state_dict(optimizer_state["sched"])
        while state["phase_update"] < total:
            batch = source(rng)
            loss, stats = imitation_loss(net, batch, args.goal_coef, args.stop_weight)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), args.max_grad_norm * 10)
            opt.step()
            sched.step()
            state["phase_update"] += 1
            state["update"] += 1
            state["samples"] += sum(len(e.depth_mm) for e in batch)
            row = {"phase": phase, "update": state["update"], "env_steps": state["env_steps"],
                   "samples": state["samples"], "wall_s": round(time.monotonic() - started, 1),
                   "lr": opt.param_groups[0]["lr"], "loss": loss.item(), **stats}  # fmt: skip
            if extra and state["phase_update"] == 1:
                row.update(extra)
            log.add(**row)
            if state["phase_update"] % 50 == 0:
                print(f"{phase} {state['phase_update']}/{total}  ce {stats['ce']:.3f}  acc {stats['accuracy']:.3f}  "
                      f"goal {stats['goal_loss']:.4f}  {time.monotonic() - started:.0f}s", flush=True)  # fmt: skip
            wrapped = {"opt": opt.state_dict(), "sched": sched.state_dict()}
            save_if_due(None, _Wrapped(wrapped))
            maybe_halt(_Wrapped(wrapped))

    demos = DemoEpisodes(args.demos) if args.demos else None
    if demos is not None:
        got = demos.data.settings
        if config.use_rgb and not demos.data.has_rgb:
            raise UserError(f"{args.demos} holds no RGB; the rgbd variant needs `skena-bench demos collect --rgb "
                            "--renderer tiny`")  # fmt: skip
        if (got["resolution"], got["sketch_size"]) != (config.resolution, config.sketch_size):
            raise UserError(
                f"{args.demos} holds {got['resolution']} px depth and {got['sketch_size']} px sketches; the model "
                f"reads {config.resolution} px and {config.sketch_size} px: collect with `skena-bench demos collect "
                f"--resolution {config.resolution} --sketch-size {config.sketch_size}`"
            )

    def demo_batch(generator: np.random.Generator) -> list[ImitationEpisode]:
        assert demos is not None
        return [demos[int(i)] for i in generator.integers(0, len(demos), size=args.bc_episodes)]

    # 1. BC ------------------------------------------------------------------------------------------------------
    if state["phase"] == "bc":
        if args.bc_updates:
            imitation_updates(demo_batch, args.bc_updates, "bc")
        state.update(phase="dagger", phase_update=0)
        optimizer_state = None
        checkpoint()

    # 2. DAgger ----------------------------------------------------------------------------------------------------
    if state["phase"] == "dagger":
        env = make_env(args, config) if args.dagger_rounds else None
        while state["dagger_round"] < args.dagger_rounds:
            r = state["dagger_round"]
            extra: dict[str, Any] = {}
            if not state["dagger_collected"]:
                slot, beta, results = Slot(env, config), args.dagger_beta * 0.5**r, []
                net.eval()
                with torch.no_grad():
                    for index in episode_indices(rng, args.dagger_episodes, train_size(env)):
                        ep, result = dagger_episode(net, slot, index, beta, rng, args)
                        dagger_data.append(ep)
                        results.append(result)
                        state["env_steps"] += len(ep.depth_mm)
                net.train()
                success = float(np.mean([x["success"] for x in results]))
                spl = float(np.mean([x["spl"] for x in results]))
                print(f"dagger round {r + 1}/{args.dagger_rounds}: beta {beta:.3f}  success {success:.3f}  "
                      f"SPL {spl:.3f}  ({len(dagger_data)} DAgger episodes)", flush=True)  # fmt: skip
                state.update(dagger_collected=True, phase_update=0, last_dagger={"episodes": len(results),
                             "success": success, "spl": spl})  # fmt: skip
                optimizer_state = None
                checkpoint()
            extra = dict(state.get("last_dagger", {}))

            def mixed_batch(generator: np.random.Generator) -> list[ImitationEpisode]:
                half = args.bc_episodes // 2 if demos is not None else 0
                picks = generator.integers(0, len(dagger_data), size=args.bc_episodes - half)
                return (demo_batch(generator)[:half] if half else []) + [dagger_data[int(i)] for i in picks]

            imitation_updates(mixed_batch, args.dagger_updates, "dagger", extra)
            state.update(dagger_round=r + 1, dagger_collected=False, phase_update=0)
            optimizer_state = None
            checkpoint()
        if env is not None:
            env.close()
        state.update(phase="ppo", phase_update=0)
        checkpoint()

    # 3. PPO -------------------------------------------------------------------------------------------------------
    if state["phase"] == "ppo" and args.total_steps > 0:
        ppo(args, net, config, state, rng, log, ppo_state, optimizer_state, save_if_due, maybe_halt, started)
        state.update(phase="done")
        checkpoint()

    # The agent's file: the config and the weights, nothing to resume.
    model_path = out / "model.pt"
    meta = {"variant": args.variant, "seed": args.seed, "updates": state["update"], "env_steps": state["env_steps"],
            "samples": state["samples"], "wall_s": round(time.monotonic() - started, 1),
            "args": dataclasses.asdict(dataclasses.replace(args, resume=False, halt_after_updates=0))}  # fmt: skip
    save_atomic({"config": config.to_dict(), "model": net.state_dict(), "meta": meta}, model_path)
    (out / "model.json").write_text(json.dumps(meta, indent=1) + "\n")
    plot_curve(log.rows, out / "curve.png")
    print(f"wrote {model_path} ({meta['updates']} updates, {meta['env_steps']} env steps, {meta['wall_s']:.0f} s)")
    return model_path


class _Wrapped:
    """An optimizer-like holder of a state dict, so BC's (optimizer, scheduler) pair checkpoints as one."""

    def __init__(self, state: dict[str, Any]):
        self._state = state

    def state_dict(self) -> dict[str, Any]:
        return self._state


def train_size(env) -> int:
    """Episodes in the train split (indices are drawn from all of them)."""
    return int(env.dataset.manifest.splits["train"].episodes)


def ppo(args, net, config, state, rng, log, ppo_state, optimizer_state, save_if_due, maybe_halt, started) -> None:
    """PPO with the GRU and DAGP's goal loss, CleanRL-style: collect a rollout, then update on whole sequences."""
    n, steps = args.num_envs, args.rollout
    num_updates = max(1, args.total_steps // (n * steps))
    optimizer = torch.optim.AdamW(net.parameters(), lr=args.lr, eps=1e-5, weight_decay=args.weight_decay)
    slots = [Slot(make_env(args, config), config) for _ in range(n)]
    size = train_size(slots[0].env)
    if ppo_state is not None:  # resume: the same episodes, in the same state
        optimizer.load_state_dict(optimizer_state)
        for slot, (index, actions) in zip(slots, ppo_state["episodes"]):
            slot.replay(index, actions)
        hidden, starts = ppo_state["hidden"], ppo_state["starts"]
        ended = ppo_state["ended"]
    else:
        for slot, index in zip(slots, episode_indices(rng, n, size)):
            slot.reset(index)
        hidden, starts = net.initial_state(n), torch.ones(n)
        ended = []

    def snapshot() -> dict[str, Any]:
        return {
            "episodes": [(s.index, list(s.actions)) for s in slots],
            "hidden": hidden,
            "starts": starts,
            "ended": ended,
        }

    while state["phase_update"] < num_updates:
        update = state["phase_update"] + 1
        frac = 1.0 - (update - 1.0) / num_updates
        lr_now, clip_now = frac * args.lr, frac * args.clip
        for group in optimizer.param_groups:
            group["lr"] = lr_now
        # -- rollout ----------------------------------------------------------------------------------------------
        sketches: dict[int, dict[str, torch.Tensor]] = {}
        uid_of = [0] * n
        for e, slot in enumerate(slots):
            uid_of[e] = len(sketches)
            sketches[uid_of[e]] = sketch_tensors(slot.obs)
        net.eval()
        with torch.no_grad():
            codes = [net.encode_sketch(sketches[uid_of[e]]) for e in range(n)]
        buf: dict[str, list] = {k: [] for k in ("obs", "uid", "prev", "start", "action", "logprob", "value", "reward",
                                                "done", "goal")}  # fmt: skip
        initial_hidden = hidden.clone()
        rewards_sum = 0.0
        with torch.no_grad():
            for _ in range(steps):
                obs = step_tensors([s.obs for s in slots], [s.map for s in slots], config)
                prev = torch.tensor([s.prev_action for s in slots])
                inputs, _ = net.step_inputs(obs, stack_codes(codes), prev)
                logits, value, hidden = net.recurrent(inputs[None], hidden, starts[None])
                dist = torch.distributions.Categorical(logits=logits[0])
                action = dist.sample()
                buf["obs"].append(obs)
                buf["uid"].append(torch.tensor(uid_of))
                buf["prev"].append(prev)
                buf["start"].append(starts.clone())
                buf["action"].append(action)
                buf["logprob"].append(dist.log_prob(action))
                buf["value"].append(value[0])
                buf["goal"].append(torch.from_numpy(np.stack([s.info["goal"] for s in slots])))
                reward_now, done_now = torch.zeros(n), torch.zeros(n)
                for e, slot in enumerate(slots):
                    reward, done = slot.step(int(action[e]))
                    reward_now[e], done_now[e] = reward, float(done)
                    if done:
                        result = slot.env.measure.result()
                        ended.append((float(result["success"]), float(result["spl"])))
                        slot.reset(episode_indices(rng, 1, size)[0])
                        uid_of[e] = len(sketches)
                        sketches[uid_of[e]] = sketch_tensors(slot.obs)
                        codes[e] = net.encode_sketch(sketches[uid_of[e]])
                rewards_sum += float(reward_now.sum())
                buf["reward"].append(reward_now)
                buf["done"].append(done_now)
                starts = done_now
                state["env_steps"] += n
            obs = step_tensors([s.obs for s in slots], [s.map for s in slots], config)
            inputs, _ = net.step_inputs(obs, stack_codes(codes), torch.tensor([s.prev_action for s in slots]))
            _, next_value, _ = net.recurrent(inputs[None], hidden, starts[None])
            next_value = next_value[0]
        # -- GAE (a step's "done" ends its episode: the next value does not count) ---------------------------------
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
        # -- update on whole sequences, minibatches split by env --------------------------------------------------
        net.train()
        old_logprob, actions = torch.stack(buf["logprob"]), torch.stack(buf["action"])
        step_starts, uids, prevs = torch.stack(buf["start"]), torch.stack(buf["uid"]), torch.stack(buf["prev"])
        goals = torch.stack(buf["goal"])
        obs_all = {k: torch.stack([o[k] for o in buf["obs"]]) for k in buf["obs"][0]}  # (T, n, ...)
        envs_per_batch = n // args.minibatches
        stats: dict[str, list[float]] = {"policy_loss": [], "value_loss": [], "entropy": [], "goal_loss": []}
        for _ in range(args.epochs):
            order = torch.randperm(n)
            for mb in range(args.minibatches):
                envs = order[mb * envs_per_batch : (mb + 1) * envs_per_batch]
                flat_uid = uids[:, envs].reshape(-1)
                unique, inverse = torch.unique(flat_uid, return_inverse=True)
                code = net.encode_sketch(stack_codes([sketches[int(u)] for u in unique]))
                obs_mb = {k: v[:, envs].reshape(-1, *v.shape[2:]) for k, v in obs_all.items()}
                inputs, goal = net.step_inputs(obs_mb, {k: v[inverse] for k, v in code.items()},
                                               prevs[:, envs].reshape(-1))  # fmt: skip
                logits, value, _ = net.recurrent(inputs.reshape(steps, len(envs), -1), initial_hidden[:, envs],
                                                 step_starts[:, envs])  # fmt: skip
                dist = torch.distributions.Categorical(logits=logits)
                logprob = dist.log_prob(actions[:, envs])
                ratio = (logprob - old_logprob[:, envs]).exp()
                adv = advantages[:, envs]
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                pg_loss = torch.max(-adv * ratio, -adv * ratio.clamp(1 - clip_now, 1 + clip_now)).mean()
                v_loss = 0.5 * (value - returns[:, envs]).pow(2).mean()
                entropy = dist.entropy().mean()
                g_loss = goal_loss(goal, goals[:, envs].reshape(-1, 2)) if goal is not None else torch.zeros(())
                actor_on = 0.0 if update <= args.critic_warmup else 1.0
                loss = (
                    actor_on * (pg_loss - args.entropy_coef * entropy)
                    + args.value_coef * v_loss
                    + args.goal_coef * g_loss
                )
                optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(net.parameters(), args.max_grad_norm)
                optimizer.step()
                for k, v in (
                    ("policy_loss", pg_loss),
                    ("value_loss", v_loss),
                    ("entropy", entropy),
                    ("goal_loss", g_loss),
                ):
                    stats[k].append(v.item())
        state["phase_update"] = update
        state["update"] += 1
        recent = ended[-100:]
        row = {"phase": "ppo", "update": state["update"], "env_steps": state["env_steps"], "samples": state["samples"],
               "wall_s": round(time.monotonic() - started, 1), "lr": lr_now,
               "episodes": len(ended), "success": float(np.mean([s for s, _ in recent])) if recent else "",
               "spl": float(np.mean([p for _, p in recent])) if recent else "",
               "mean_reward": rewards_sum / (n * steps),
               **{k: float(np.mean(v)) for k, v in stats.items()}}  # fmt: skip
        log.add(**row)
        print(f"ppo {update}/{num_updates}  steps {state['env_steps']}  success(100) {row['success']}  "
              f"reward/step {row['mean_reward']:.3f}  {time.monotonic() - started:.0f}s", flush=True)  # fmt: skip
        save_if_due(snapshot(), optimizer)
        maybe_halt(optimizer, snapshot())
    for slot in slots:
        slot.env.close()


def main(argv: list[str] | None = None) -> int:
    return cli_main(__doc__.split("\n")[0], Args, train, argv, variant={"choices": list(VARIANTS)})


if __name__ == "__main__":
    raise SystemExit(main())
