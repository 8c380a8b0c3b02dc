"""A training run's checkpoint against its held-out demonstrations, by step of the episode.

    python -m skena_baselines.skenavigator.heldout RUN [--episodes 100]

Plays the first ``--episodes`` of the run's held-out demonstration episodes (``--holdout-episodes`` of the run, from
its ``--demos``) through the checkpoint's network, no gradients, and prints the action accuracy against the expert
and the expert's forward share per band of steps (0-4, 5-19, 20-39, 40-79, 80 on), then over every step.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from skena_baselines.skenavigator.model import SkeNavigatorNet
from skena_baselines.skenavigator.train import Args, DemoEpisodes, evaluation_outputs, model_config

from skena_bench.errors import UserError

BANDS = ((0, 5), (5, 20), (20, 40), (40, 80), (80, None))
"""Bands of steps, [first, last + 1); None: to the end."""


def by_step(run: Path, episodes: int = 100) -> list[dict]:
    """One row per band (and one for all steps): steps, accuracy, the expert's forward share."""
    path = run / "checkpoint.pt"
    if not path.is_file():
        raise UserError(f"{path}: no checkpoint; give the --out directory of a training run")
    saved = torch.load(path, weights_only=False, map_location="cpu")
    known = set(Args.__dataclass_fields__)
    args = Args(**{k: v for k, v in saved["args"].items() if k in known and k not in ("split",)})
    if not args.holdout_episodes or not args.demos:
        raise UserError(f"{run} was trained without --holdout-episodes: it has no held-out demonstrations")
    config = model_config(args)
    net = SkeNavigatorNet(config)
    net.load_state_dict(saved["parts"]["model"])
    demos = DemoEpisodes(args.demos, config, str(args.task_version), args.holdout_episodes)
    outs = evaluation_outputs(net, [demos[i] for i in list(demos.held_out())[:episodes]])
    right = torch.cat([(o.logits.argmax(1) == o.labels) for o in outs]).float()
    labels = torch.cat([o.labels for o in outs])
    step = torch.cat([o.step for o in outs])
    rows = []
    for first, end in (*BANDS, (0, None)):
        inside = (step >= first) & (step < end if end is not None else torch.ones_like(step, dtype=torch.bool))
        name = "all" if (first, end) == (0, None) else f"{first}-{end - 1}" if end else f"{first}+"
        rows.append({"steps": name, "count": int(inside.sum()), "accuracy": float(right[inside].mean()),
                     "expert_forward": float((labels[inside] == 1).float().mean())})  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="the run's --out directory")
    ap.add_argument("--episodes", type=int, default=100, help="held-out episodes to play (the first of them)")
    a = ap.parse_args(argv)
    for row in by_step(a.run, a.episodes):
        print(f"steps {row['steps']}: {row['count']} steps, accuracy {row['accuracy']:.3f}, "
              f"expert forward {row['expert_forward']:.3f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
