"""Ship a trained model: ``RUN/model.pt`` -> ``weights/<agent>.pt`` (float16 weights) and its training curve.

    python -m skena_baselines.skenavigator.export RUN --agent skenavigator

The weights are stored in float16 (half the size; the agent computes in float32). The shipped file is what the
committed results were measured with, so evaluate after exporting, never before.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import torch
from skena_baselines.skenavigator.agent import WEIGHTS
from skena_baselines.skenavigator.train import plot_curve

AGENTS = {"skenavigator": "full", "skenavigator-map": "map", "skenavigator-depth": "depth", "skenavigator-rgbd": "rgbd"}


def export(run: Path, agent: str, stop_threshold: float | None = None, weights: Path = WEIGHTS) -> Path:
    saved = torch.load(run / "model.pt", map_location="cpu", weights_only=True)
    variant = saved["meta"]["variant"]
    if AGENTS[agent] != variant:
        raise SystemExit(f"{run} trained variant {variant!r}; the agent {agent!r} plays {AGENTS[agent]!r}")
    weights.mkdir(parents=True, exist_ok=True)
    half = {k: (v.half() if v.is_floating_point() else v) for k, v in saved["model"].items()}
    out = weights / f"{agent}.pt"
    meta = dict(saved["meta"])
    if stop_threshold is not None:
        meta["stop_threshold"] = float(stop_threshold)
    torch.save({"config": saved["config"], "model": half, "meta": meta}, out)
    if (run / "log.csv").is_file():  # redrawn from the log, so every shipped curve is drawn by the same code
        with (run / "log.csv").open() as f:
            plot_curve(list(csv.DictReader(f)), weights / f"{agent}_curve.png")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", type=Path, help="the training run's --out directory")
    parser.add_argument("--agent", required=True, choices=list(AGENTS), help="the agent that will load it")
    parser.add_argument("--stop-threshold", type=float, help="STOP when its probability reaches this (chosen on "
                        "train episodes); otherwise sample among the moves")  # fmt: skip
    args = parser.parse_args(argv)
    out = export(args.run, args.agent, args.stop_threshold)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
