"""Ship a trained model: ``RUN/model.pt`` -> ``weights/<agent>.pt`` (float16 weights) and its training curve.

    python -m skena_baselines.skenavigator.export RUN --agent skenavigator

The weights are stored in float16 (half the size; the agent computes in float32). The shipped file is what the
committed results were measured with, so evaluate after exporting, never before.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from skena_baselines.checkpoints import CheckpointError, read_checkpoint
from skena_baselines.skenavigator.agent import WEIGHTS
from skena_baselines.skenavigator.train import plot_curve
from skena_baselines.training import ship_half

AGENTS = {"skenavigator": "full", "skenavigator-map": "map", "skenavigator-depth": "depth", "skenavigator-rgbd": "rgbd"}


def export(run: Path, agent: str, stop_threshold: float | None = None, weights: Path = WEIGHTS,
           stop_distance: float | None = None) -> Path:  # fmt: skip
    saved = read_checkpoint(run / "model.pt", "SkeNavigator", "give the --out directory of a finished training run")
    variant = saved.get("meta", {}).get("variant")
    if AGENTS[agent] != variant:
        raise SystemExit(f"{run} trained variant {variant!r}; the agent {agent!r} plays {AGENTS[agent]!r}")
    meta = dict(saved["meta"])
    if stop_threshold is not None:
        meta["stop_threshold"] = float(stop_threshold)
    if stop_distance is not None:  # a model with the distance head (task v2) STOPs by it
        meta["stop_distance"] = float(stop_distance)
    return ship_half(saved, meta, weights / f"{agent}.pt", run, weights / f"{agent}_curve.png", plot_curve)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", type=Path, help="the training run's --out directory")
    parser.add_argument("--agent", required=True, choices=list(AGENTS), help="the agent that will load it")
    parser.add_argument("--stop-threshold", type=float, help="STOP when its probability reaches this (chosen on "
                        "train episodes); otherwise sample among the moves")  # fmt: skip
    parser.add_argument("--stop-distance", type=float, help="with the distance head (task v2): STOP when the "
                        "predicted distance to the goal is at most this many metres (default 0.8)")  # fmt: skip
    args = parser.parse_args(argv)
    try:
        out = export(args.run, args.agent, args.stop_threshold, stop_distance=args.stop_distance)
    except CheckpointError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
