"""Ship a trained FloDiff: ``RUN/model.pt`` -> ``weights/flodiff.pt`` (float16 EMA weights), its curve and STOP rule.

    python -m skena_baselines.flodiff.export RUN --stop-distance 0.75

The shipped file is what the committed results were measured with: evaluate after exporting, never before.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from skena_baselines.checkpoints import CheckpointError, read_checkpoint
from skena_baselines.flodiff.agent import WEIGHTS
from skena_baselines.flodiff.train import plot_curve
from skena_baselines.training import ship_half


def export(run: Path, stop_distance: float, replan_every: int, weights: Path = WEIGHTS) -> Path:
    saved = read_checkpoint(run / "model.pt", "FloDiff", "give the --out directory of a finished training run")
    meta = {**saved.get("meta", {}), "stop_distance": float(stop_distance), "replan_every": int(replan_every)}
    meta["args"] = json.loads((run / "model.json").read_text())["args"]
    return ship_half(saved, meta, weights / "flodiff.pt", run, weights / "flodiff_curve.png", plot_curve)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", type=Path, help="the training run's --out directory")
    parser.add_argument("--stop-distance", type=float, required=True, help="metres (chosen on train episodes)")
    parser.add_argument("--replan-every", type=int, default=4, help="steps per plan (chosen on train episodes)")
    args = parser.parse_args(argv)
    try:
        out = export(args.run, args.stop_distance, args.replan_every)
    except CheckpointError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
