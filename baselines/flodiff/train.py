"""Train FloDiff by imitation of the shortest-path expert's demonstrations (the train split only).

    python -m skena_baselines.flodiff.train --out runs/flodiff --demos DEMOS --updates 20000

One file, top to bottom: arguments, the demonstrations as training windows, the loss, then the loop. As published
(FloNa's FloDiff, after NoMaD): each sample is a window of the expert's episode, the current and ``context`` past
depth frames, the sketch and markers, the odometry pose, and as targets the next ``horizon`` waypoints of the
expert's path in the agent's frame and the geodesic distance to the goal. The loss is
``alpha * MSE(distance) + (1 - alpha) * MSE(noise)`` with alpha = 1e-3, the noise added by ``diffusers``'
``DDPMScheduler`` at a random step of 10; AdamW at 1e-4 with a cosine schedule (``diffusers.optimization``); an
exponential moving average of the weights (``diffusers.training_utils.EMAModel``), which is what the agent plays.

The last ``holdout`` episodes of the collection (train-split episodes too) are never trained on; every
``eval_every`` updates the EMA model's noise loss (at fixed noise and steps) and its distance error on them are
logged, which is the curve to read for over-fitting.

Task versions (``--task-version``): 1 (the default; the shipped model) trains a model that reads the start heading
(``sketch_heading``) on task v1's demonstrations; 2 (the paper's task: the start and goal markers only) one without
the heading input (``TASK_V2``) on demonstrations collected with ``skena-bench demos collect --task-version 2``.

Resume: ``checkpoint.pt`` (every ``checkpoint_minutes``) holds the weights, the EMA, the optimiser and its
schedule, every generator and the log so far; ``--resume`` continues a killed run exactly (the same final weights as
a run never stopped).

Outputs in ``--out``: ``checkpoint.pt``, ``model.pt`` (the EMA weights and config the agent loads, at the end),
``model.json``, ``log.csv`` and ``curve.png``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from skena_baselines.common import parameter_count
from skena_baselines.flodiff.model import FloDiffConfig, FloDiffNet, scheduler
from skena_baselines.training import Progress, Run, RunArgs, cli_main, open_demos
from torch.nn import functional as F

from skena_bench.config import TASK_VERSIONS
from skena_bench.errors import InvalidArgument, UserError

TASK_V2 = {"heading_input": False}
"""What ``--task-version 2`` sets in the model's config: no heading input (task v2 gives none; the markers go in
without it, ``FloDiffConfig.heading_input``)."""


@dataclass(frozen=True)
class Args(RunArgs):
    """Every setting of a training run (``--help`` lists them; ``RunArgs`` has those of every trainer)."""

    demos: str
    """Expert demonstrations (a `skena-bench demos collect` directory at 64 px depth and 128 px sketches, collected
    under the run's task version)."""
    task_version: str = "1"
    """Task version of the model and its demonstrations: 1, the start heading given (the shipped model reads it), or
    2, the markers only (no heading input)."""
    updates: int = 20000
    """Optimiser updates."""
    batch_size: int = 64
    """Windows per update."""
    lr: float = 1e-4
    """AdamW learning rate (as published), cosine-decayed to 0 after the warm-up."""
    warmup: int = 500
    """Linear warm-up updates of the learning rate."""
    weight_decay: float = 1e-2
    """AdamW weight decay."""
    alpha: float = 1e-3
    """Weight of the distance loss; the noise loss gets 1 - alpha (as published)."""
    ema_power: float = 0.75
    """EMA warm-up power (diffusers' EMAModel: decay 1 - (1 + step)^-power, at most 0.9999)."""
    holdout: int = 100
    """Last episodes of the collection kept out of training, for the held-out losses."""
    eval_every: int = 250
    """Updates between two held-out evaluations (and the printed progress line)."""
    context: int = 3
    """Past depth frames besides the current one."""
    horizon: int = 8
    """Future waypoints predicted."""
    waypoint_stride: int = 2
    """Env steps between two waypoints."""
    max_grad_norm: float = 1.0
    """Gradient norm clip."""

    def check(self) -> None:
        super().check()
        for name in ("updates", "batch_size", "eval_every", "horizon", "waypoint_stride"):
            if getattr(self, name) < 1:
                raise InvalidArgument(f"--{name.replace('_', '-')} {getattr(self, name)}; give a positive number")
        if not 0.0 <= self.alpha <= 1.0:
            raise InvalidArgument(f"--alpha {self.alpha}; give a weight in [0, 1]")
        if self.holdout < 0 or self.context < 0:
            raise InvalidArgument("--holdout and --context must not be negative")
        if self.task_version not in TASK_VERSIONS:
            raise InvalidArgument(f"--task-version {self.task_version}: FloDiff trains on task v1 (the start "
                                  "heading given, as the shipped model reads it) or v2 (the markers only); give 1 "
                                  "or 2")  # fmt: skip


def model_config(args: Args) -> FloDiffConfig:
    """The network of the run: its sizes, and under task v2 no heading input (``TASK_V2``)."""
    flags = TASK_V2 if args.task_version == "2" else {}
    return FloDiffConfig(context=args.context, horizon=args.horizon, waypoint_stride=args.waypoint_stride, **flags)


# -- the demonstrations as windows -----------------------------------------------------------------------------------


class Windows:
    """Every transition of a collection, held in memory, cut into FloDiff's training windows.

    Depth is kept as uint16 millimetres (as stored) and sketches once per episode; ``batch(idx)`` builds, for
    transition ``i`` of episode ``e`` at step ``t``: the frames of steps ``t - context .. t`` (the first frame
    repeated before the episode's start), the pose, the sketch and markers, the waypoints (the positions at steps
    ``t + k * stride``, k = 1..horizon, held at the episode's last position after its end, in the frame of the
    agent at ``t``, divided by ``waypoint_scale`` and clipped to [-1, 1]) and the geodesic distance.

    The demonstrations must be of the task version the model is for (``FloDiffConfig.task_version``); without
    ``heading_input`` the heading (NaN in task v2's demonstrations) is neither kept nor in a batch.
    """

    def __init__(self, root: str, config: FloDiffConfig, chunk: int = 20000):
        data = open_demos(root, config.resolution, config.sketch_size, task_version=config.task_version)
        self.config = config
        n = len(data)
        steps = [e["steps"] for e in data.episodes()]
        self.offsets = np.concatenate([[0], np.cumsum(steps)]).astype(np.int64)
        if self.offsets[-1] != n:
            raise UserError(f"{root}: its episodes hold {self.offsets[-1]} steps but its shards {n}; "
                            f"check it with `skena-bench demos verify {root}`")  # fmt: skip
        r, e = config.resolution, len(steps)
        self.depth_mm = np.empty((n, r, r), np.uint16)
        self.pose = np.empty((n, 3), np.float32)
        self.distance = np.empty(n, np.float32)
        for lo in range(0, n, chunk):
            b = data.numpy_batch(np.arange(lo, min(lo + chunk, n)), keys=("depth", "pose", "distance"))
            self.depth_mm[lo : lo + len(b["pose"])] = np.rint(b["depth"][:, 0] * 1000.0).astype(np.uint16)
            self.pose[lo : lo + len(b["pose"])] = b["pose"]
            self.distance[lo : lo + len(b["pose"])] = b["distance"]
        sketches = data.episode_sketches()
        self.sketch = sketches["sketch"]
        keys = ("sketch_start", "sketch_goal") + (("sketch_heading",) if config.heading_input else ())
        self.markers = np.concatenate([sketches[k] for k in keys], axis=1)  # start (2), goal (2) (, heading: task v1)
        self.episode = np.repeat(np.arange(e), steps)

    @property
    def episodes(self) -> int:
        return len(self.offsets) - 1

    def transitions(self, first_episode: int, end_episode: int) -> np.ndarray:
        """Indices of every transition of episodes ``first_episode .. end_episode - 1``."""
        return np.arange(self.offsets[first_episode], self.offsets[end_episode])

    def batch(self, idx: np.ndarray) -> dict[str, torch.Tensor]:
        c = self.config
        ep = self.episode[idx]
        lo, hi = self.offsets[ep], self.offsets[ep + 1] - 1
        past = np.clip(idx[:, None] + np.arange(-c.context, 1)[None], lo[:, None], None)
        future = np.clip(idx[:, None] + c.waypoint_stride * np.arange(1, c.horizon + 1)[None], None, hi[:, None])
        here = self.pose[idx]
        d = self.pose[future, :2] - here[:, None, :2]
        cos, sin = np.cos(here[:, 2])[:, None], np.sin(here[:, 2])[:, None]
        ahead = np.stack([cos * d[..., 0] + sin * d[..., 1], -sin * d[..., 0] + cos * d[..., 1]], axis=-1)
        waypoints = np.clip(ahead / c.waypoint_scale, -1.0, 1.0).astype(np.float32)
        markers = self.markers[ep]
        batch = {
            "depth": torch.from_numpy(self.depth_mm[past].astype(np.float32) / 1000.0),
            "sketch": torch.from_numpy(self.sketch[ep]),
            "pose": torch.from_numpy(here),
            "sketch_start": torch.from_numpy(markers[:, 0:2]),
            "sketch_goal": torch.from_numpy(markers[:, 2:4]),
            "waypoints": torch.from_numpy(waypoints),
            "distance": torch.from_numpy(self.distance[idx]),
        }
        if c.heading_input:
            batch["sketch_heading"] = torch.from_numpy(markers[:, 4:5])
        return batch


# -- the loss --------------------------------------------------------------------------------------------------------


def losses(net: FloDiffNet, noise_scheduler, batch: dict[str, torch.Tensor], noise: torch.Tensor, steps: torch.Tensor):
    """(noise MSE, distance MSE, distance mean absolute error) of a batch at the given noise and diffusion steps."""
    condition = net.condition(batch)
    noisy = noise_scheduler.add_noise(batch["waypoints"], noise, steps)
    noise_loss = F.mse_loss(net.noise(noisy, steps, condition), noise)
    predicted = net.predict_distance(condition)
    return noise_loss, F.mse_loss(predicted, batch["distance"]), (predicted - batch["distance"]).abs().mean()


# -- the log and the curve -------------------------------------------------------------------------------------------


LOG_FIELDS = ["update", "samples", "wall_s", "lr", "loss", "noise_loss", "distance_loss", "heldout_noise_loss",
              "heldout_distance_mae"]  # fmt: skip
"""The columns of ``log.csv``: one row per update, the held-out losses every ``eval_every`` updates."""


def plot_curve(rows: list[dict[str, Any]], path: Path) -> None:
    """Training and held-out noise loss, and the distance head's held-out error, against samples seen."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    x = np.array([int(r["samples"]) for r in rows])
    noise = np.array([float(r["noise_loss"]) for r in rows])
    if len(noise):
        width = max(1, min(100, len(noise) // 10))
        smooth = np.convolve(noise, np.ones(width) / width, mode="valid")
        axes[0].plot(x[width - 1 :], smooth, lw=0.9, label=f"train (mean of {width} updates)")
    held = [r for r in rows if r.get("heldout_noise_loss") not in ("", None)]
    if held:
        hx = [int(r["samples"]) for r in held]
        axes[0].plot(hx, [float(r["heldout_noise_loss"]) for r in held], "o-", ms=3, label="held-out episodes (EMA)")
        axes[1].plot(hx, [float(r["heldout_distance_mae"]) for r in held], "o-", ms=3, color="C2")
    axes[0].set_yscale("log")
    axes[0].set_title("noise-prediction loss (MSE)")
    axes[0].set_xlabel("samples seen")
    axes[0].legend(fontsize=8)
    axes[1].set_title("distance head on held-out episodes: mean |error| (m)")
    axes[1].set_xlabel("samples seen")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- the run ---------------------------------------------------------------------------------------------------------


@dataclass
class HeldOut:
    """Windows of the held-out episodes (at most 512), with fixed noise and diffusion steps: one evaluation's losses
    compare with the next one's."""

    batch: dict[str, torch.Tensor]
    noise: torch.Tensor
    steps: torch.Tensor

    @classmethod
    def of(cls, data: Windows, idx: np.ndarray) -> HeldOut:
        picked = np.sort(np.random.default_rng(12345).choice(idx, size=min(512, len(idx)), replace=False))
        g = torch.Generator().manual_seed(12345)
        noise = torch.randn(len(picked), data.config.horizon, 2, generator=g)
        steps = torch.randint(0, data.config.diffusion_steps, (len(picked),), generator=g)
        return cls(data.batch(picked), noise, steps)

    def losses(self, net: FloDiffNet, noise_scheduler) -> dict[str, float]:
        """``net``'s noise loss and distance error on these windows."""
        with torch.no_grad():
            noise_loss, _, mae = losses(net, noise_scheduler, self.batch, self.noise, self.steps)
        return {"heldout_noise_loss": noise_loss.item(), "heldout_distance_mae": mae.item()}


def train(args: Args) -> Path:
    """Train as ``args`` say (resuming with ``--resume``); writes the run's files and returns its model.pt."""
    run = Run(args, Progress(), LOG_FIELDS)
    progress = run.progress
    from diffusers.optimization import get_scheduler
    from diffusers.training_utils import EMAModel

    config = model_config(args)
    data = Windows(args.demos, config)
    if data.episodes <= args.holdout:
        raise UserError(f"{args.demos} holds {data.episodes} episodes, not more than --holdout {args.holdout}; "
                        "collect more or lower --holdout")  # fmt: skip
    train_idx = data.transitions(0, data.episodes - args.holdout)
    held_idx = data.transitions(data.episodes - args.holdout, data.episodes)
    held = HeldOut.of(data, held_idx) if len(held_idx) else None

    net = FloDiffNet(config)
    noise_scheduler = scheduler(config)
    optimizer = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    lr_schedule = get_scheduler("cosine", optimizer, num_warmup_steps=args.warmup, num_training_steps=args.updates)
    ema = EMAModel(net.parameters(), power=args.ema_power)
    ema_net = FloDiffNet(config)  # the EMA's weights, for the held-out losses and the agent's file
    run.resume(model=net, ema=ema, optimizer=optimizer, lr_schedule=lr_schedule)
    print(f"FloDiff, task v{args.task_version}: {parameter_count(net):,} parameters; {len(train_idx):,} training "
          f"windows from {data.episodes - args.holdout} episodes, {len(held.steps) if held else 0} held-out",
          flush=True)  # fmt: skip

    net.train()
    while progress.update < args.updates:
        idx = run.rng.choice(train_idx, size=args.batch_size)
        batch = data.batch(idx)
        noise = torch.randn(args.batch_size, config.horizon, 2)
        steps = torch.randint(0, config.diffusion_steps, (args.batch_size,))
        noise_loss, distance_loss, _ = losses(net, noise_scheduler, batch, noise, steps)
        loss = args.alpha * distance_loss + (1 - args.alpha) * noise_loss
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), args.max_grad_norm)
        optimizer.step()
        lr_schedule.step()
        ema.step(net.parameters())
        progress.update += 1
        progress.samples += args.batch_size
        row = {"update": progress.update, "samples": progress.samples, "wall_s": round(run.elapsed(), 1),
               "lr": optimizer.param_groups[0]["lr"], "loss": loss.item(), "noise_loss": noise_loss.item(),
               "distance_loss": distance_loss.item()}  # fmt: skip
        if progress.update % args.eval_every == 0 or progress.update == args.updates:
            if held is not None:
                ema.copy_to(ema_net.parameters())
                row.update(held.losses(ema_net, noise_scheduler))
            print(f"update {progress.update}/{args.updates}  noise {noise_loss.item():.4f}  "
                  f"held-out noise {row.get('heldout_noise_loss', float('nan')):.4f}  "
                  f"distance mae {row.get('heldout_distance_mae', float('nan')):.2f} m  "
                  f"{run.elapsed():.0f}s", flush=True)  # fmt: skip
        run.log.add(**row)
        run.tick()
    run.save()

    ema.copy_to(ema_net.parameters())
    meta = {"task_version": args.task_version, "seed": args.seed, "updates": progress.update,
            "samples": progress.samples, "wall_s": round(run.elapsed(), 1), "demos": str(args.demos),
            "demos_settings": json.loads((Path(args.demos) / "index.json").read_text())["settings"]}  # fmt: skip
    model_path = run.write_model(config.to_dict(), ema_net.state_dict(), meta,
                                 {"args": args.saved(), "config": config.to_dict(), **meta})  # fmt: skip
    plot_curve(run.log.rows, run.out / "curve.png")
    print(f"wrote {model_path} ({progress.samples:,} samples, {meta['wall_s']:.0f} s)", flush=True)
    return model_path


def main(argv: list[str] | None = None) -> int:
    return cli_main(__doc__.split("\n")[0], Args, train, argv)


if __name__ == "__main__":
    raise SystemExit(main())
