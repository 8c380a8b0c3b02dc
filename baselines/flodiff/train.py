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

Resume: ``checkpoint.pt`` (every ``checkpoint_minutes``) holds the weights, the EMA, the optimiser and its
schedule, every generator and the log so far; ``--resume`` continues a killed run exactly (the same final weights as
a run never stopped).

Outputs in ``--out``: ``checkpoint.pt``, ``model.pt`` (the EMA weights and config the agent loads, at the end),
``model.json``, ``log.csv`` and ``curve.png``.
"""

from __future__ import annotations

import dataclasses
import json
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
from skena_baselines.flodiff.model import FloDiffConfig, FloDiffNet, scheduler
from skena_baselines.training import Log, cli_main, rng_state, save_atomic, set_rng_state
from torch.nn import functional as F

from skena_bench.errors import InvalidArgument, UserError


@dataclass(frozen=True)
class Args:
    """Every setting of a training run (``--help`` lists them)."""

    out: str
    """Run directory: checkpoint.pt, model.pt, log.csv, curve.png."""
    demos: str
    """Expert demonstrations (a `skena-bench demos collect` directory at 64 px depth and 128 px sketches)."""
    seed: int = 0
    """Seed of every generator (torch, numpy)."""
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
    checkpoint_minutes: float = 5.0
    """Write checkpoint.pt at least this often (and at the end)."""
    torch_threads: int = 1
    """torch CPU threads."""
    resume: bool = False
    """Continue the run in --out from its checkpoint.pt, exactly."""
    halt_after_updates: int = 0
    """Testing aid: checkpoint and exit (as if killed) after this many updates (0: never)."""

    def check(self) -> None:
        for name in ("updates", "batch_size", "eval_every", "horizon", "waypoint_stride"):
            if getattr(self, name) < 1:
                raise InvalidArgument(f"--{name.replace('_', '-')} {getattr(self, name)}; give a positive number")
        if not 0.0 <= self.alpha <= 1.0:
            raise InvalidArgument(f"--alpha {self.alpha}; give a weight in [0, 1]")
        if self.holdout < 0 or self.context < 0:
            raise InvalidArgument("--holdout and --context must not be negative")


def model_config(args: Args) -> FloDiffConfig:
    return FloDiffConfig(context=args.context, horizon=args.horizon, waypoint_stride=args.waypoint_stride)


# -- the demonstrations as windows -----------------------------------------------------------------------------------


class Windows:
    """Every transition of a collection, held in memory, cut into FloDiff's training windows.

    Depth is kept as uint16 millimetres (as stored) and sketches once per episode; ``batch(idx)`` builds, for
    transition ``i`` of episode ``e`` at step ``t``: the frames of steps ``t - context .. t`` (the first frame
    repeated before the episode's start), the pose, the sketch and markers, the waypoints (the positions at steps
    ``t + k * stride``, k = 1..horizon, held at the episode's last position after its end, in the frame of the
    agent at ``t``, divided by ``waypoint_scale`` and clipped to [-1, 1]) and the geodesic distance.
    """

    def __init__(self, root: str, config: FloDiffConfig, chunk: int = 20000):
        from skena_bench.demos.store import DemoDataset

        data = DemoDataset(root)
        settings = data.settings
        if settings["resolution"] != config.resolution or settings["sketch_size"] != config.sketch_size:
            raise UserError(
                f"{root} holds {settings['resolution']} px depth and {settings['sketch_size']} px sketches; FloDiff "
                f"reads {config.resolution} and {config.sketch_size}: collect with `skena-bench demos collect "
                f"--resolution {config.resolution} --sketch-size {config.sketch_size} ...`"
            )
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
        self.markers = np.concatenate(  # start (2), goal (2), heading
            [sketches["sketch_start"], sketches["sketch_goal"], sketches["sketch_heading"]], axis=1
        )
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
        return {
            "depth": torch.from_numpy(self.depth_mm[past].astype(np.float32) / 1000.0),
            "sketch": torch.from_numpy(self.sketch[ep]),
            "pose": torch.from_numpy(here),
            "sketch_start": torch.from_numpy(markers[:, 0:2]),
            "sketch_goal": torch.from_numpy(markers[:, 2:4]),
            "sketch_heading": torch.from_numpy(markers[:, 4:5]),
            "waypoints": torch.from_numpy(waypoints),
            "distance": torch.from_numpy(self.distance[idx]),
        }


# -- the loss --------------------------------------------------------------------------------------------------------


def losses(net: FloDiffNet, noise_scheduler, batch: dict[str, torch.Tensor], noise: torch.Tensor, steps: torch.Tensor):
    """(noise MSE, distance MSE, distance mean absolute error) of a batch at the given noise and diffusion steps."""
    condition = net.condition(batch)
    noisy = noise_scheduler.add_noise(batch["waypoints"], noise, steps)
    noise_loss = F.mse_loss(net.noise(noisy, steps, condition), noise)
    predicted = net.predict_distance(condition)
    return noise_loss, F.mse_loss(predicted, batch["distance"]), (predicted - batch["distance"]).abs().mean()


# -- the log and the curve -------------------------------------------------------------------------------------------


class FloDiffLog(Log):
    FIELDS = ["update", "samples", "wall_s", "lr", "loss", "noise_loss", "distance_loss", "heldout_noise_loss",
              "heldout_distance_mae"]  # fmt: skip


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


def saved_args(args: Args) -> dict[str, Any]:
    return dataclasses.asdict(dataclasses.replace(args, resume=False, halt_after_updates=0))


def train(args: Args) -> Path:
    args.check()
    out = Path(args.out)
    ckpt_path = out / "checkpoint.pt"
    if args.resume and not ckpt_path.is_file():
        raise UserError(f"--resume: no checkpoint at {ckpt_path}; start the run without --resume")
    if not args.resume and ckpt_path.exists():
        raise UserError(f"{out} already holds a run (checkpoint.pt); add --resume to continue it, or pick a new --out")
    saved = None
    if args.resume:
        saved = torch.load(ckpt_path, weights_only=False)
        defaults = {f.name: f.default for f in dataclasses.fields(Args)}
        changed = [k for k, v in saved_args(args).items() if saved["args"].get(k, defaults[k]) != v]
        if changed:
            raise UserError(f"--resume with other settings than the run in {out} ({', '.join(changed)}); "
                            "give the same arguments")  # fmt: skip
    from diffusers.optimization import get_scheduler
    from diffusers.training_utils import EMAModel

    torch.set_num_threads(args.torch_threads)
    torch.manual_seed(args.seed)
    random.seed(args.seed)
    rng = np.random.default_rng(args.seed)
    config = model_config(args)
    data = Windows(args.demos, config)
    if data.episodes <= args.holdout:
        raise UserError(f"{args.demos} holds {data.episodes} episodes, not more than --holdout {args.holdout}; "
                        "collect more or lower --holdout")  # fmt: skip
    train_idx = data.transitions(0, data.episodes - args.holdout)
    held_idx = data.transitions(data.episodes - args.holdout, data.episodes)
    if len(held_idx):  # a fixed held-out batch, fixed noise and steps: comparable from one evaluation to the next
        fixed = np.random.default_rng(12345)
        held_idx = np.sort(fixed.choice(held_idx, size=min(512, len(held_idx)), replace=False))
        held = data.batch(held_idx)
        g = torch.Generator().manual_seed(12345)
        held_noise = torch.randn(len(held_idx), config.horizon, 2, generator=g)
        held_steps = torch.randint(0, config.diffusion_steps, (len(held_idx),), generator=g)

    net = FloDiffNet(config)
    noise_scheduler = scheduler(config)
    optimizer = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    lr_schedule = get_scheduler("cosine", optimizer, num_warmup_steps=args.warmup, num_training_steps=args.updates)
    ema = EMAModel(net.parameters(), power=args.ema_power)
    ema_net = FloDiffNet(config)
    state: dict[str, Any] = {"update": 0, "samples": 0, "wall_s": 0.0}
    rows: list[dict[str, Any]] = []
    if saved is not None:
        net.load_state_dict(saved["model"])
        ema.load_state_dict(saved["ema"])
        optimizer.load_state_dict(saved["optimizer"])
        lr_schedule.load_state_dict(saved["lr_schedule"])
        state, rows = saved["state"], saved["log"]
        set_rng_state(saved["rng"], rng)
        print(f"resumed {out} at update {state['update']}", flush=True)
    out.mkdir(parents=True, exist_ok=True)
    log = FloDiffLog(out / "log.csv", rows)
    started = time.monotonic() - state["wall_s"]
    last_save = time.monotonic()
    print(f"FloDiff: {parameter_count(net):,} parameters; {len(train_idx):,} training windows from "
          f"{data.episodes - args.holdout} episodes, {len(held_idx)} held-out", flush=True)  # fmt: skip

    def checkpoint() -> None:
        nonlocal last_save
        state["wall_s"] = time.monotonic() - started
        save_atomic({"args": saved_args(args), "config": config.to_dict(), "model": net.state_dict(),
                     "ema": ema.state_dict(), "optimizer": optimizer.state_dict(),
                     "lr_schedule": lr_schedule.state_dict(), "state": state, "log": log.rows,
                     "rng": rng_state(rng)}, ckpt_path)  # fmt: skip
        last_save = time.monotonic()

    def heldout() -> dict[str, float]:
        if not len(held_idx):
            return {}
        ema.copy_to(ema_net.parameters())
        with torch.no_grad():
            noise_loss, _, mae = losses(ema_net, noise_scheduler, held, held_noise, held_steps)
        return {"heldout_noise_loss": noise_loss.item(), "heldout_distance_mae": mae.item()}

    net.train()
    while state["update"] < args.updates:
        idx = rng.choice(train_idx, size=args.batch_size)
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
        state["update"] += 1
        state["samples"] += args.batch_size
        row = {"update": state["update"], "samples": state["samples"], "wall_s": round(time.monotonic() - started, 1),
               "lr": optimizer.param_groups[0]["lr"], "loss": loss.item(), "noise_loss": noise_loss.item(),
               "distance_loss": distance_loss.item()}  # fmt: skip
        if state["update"] % args.eval_every == 0 or state["update"] == args.updates:
            row.update(heldout())
            print(f"update {state['update']}/{args.updates}  noise {noise_loss.item():.4f}  "
                  f"held-out noise {row.get('heldout_noise_loss', float('nan')):.4f}  "
                  f"distance mae {row.get('heldout_distance_mae', float('nan')):.2f} m  "
                  f"{time.monotonic() - started:.0f}s", flush=True)  # fmt: skip
        log.add(**row)
        if time.monotonic() - last_save > args.checkpoint_minutes * 60:
            checkpoint()
        if args.halt_after_updates and state["update"] >= args.halt_after_updates and state["update"] < args.updates:
            checkpoint()
            print(f"halted after {state['update']} updates (--halt-after-updates)", flush=True)
            sys.stdout.flush()
            os._exit(0)
    checkpoint()
    ema.copy_to(ema_net.parameters())
    meta = {"seed": args.seed, "updates": state["update"], "samples": state["samples"],
            "wall_s": round(time.monotonic() - started, 1), "demos": str(args.demos),
            "demos_settings": json.loads((Path(args.demos) / "index.json").read_text())["settings"]}  # fmt: skip
    save_atomic({"config": config.to_dict(), "model": ema_net.state_dict(), "meta": meta}, out / "model.pt")
    (out / "model.json").write_text(json.dumps({"args": saved_args(args), "config": config.to_dict(), **meta},
                                               indent=1) + "\n")  # fmt: skip
    plot_curve(log.rows, out / "curve.png")
    print(f"wrote {out / 'model.pt'} ({state['samples']:,} samples, {meta['wall_s']:.0f} s)", flush=True)
    return out / "model.pt"


def main(argv: list[str] | None = None) -> int:
    return cli_main(__doc__.split("\n")[0], Args, train, argv)


if __name__ == "__main__":
    raise SystemExit(main())
