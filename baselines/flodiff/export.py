"""Ship a trained FloDiff: ``RUN/model.pt`` -> ``weights/flodiff.pt`` (float16 EMA weights), its curve and STOP rule.

    python -m skena_baselines.flodiff.export RUN --stop-distance 0.75

The shipped file is what the committed results were measured with: evaluate after exporting, never before.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from skena_baselines.flodiff.agent import WEIGHTS
from skena_baselines.flodiff.train import plot_curve
from skena_baselines.training import ship_half


def export(run: Path, stop_distance: float, replan_every: int, weights: Path = WEIGHTS) -> Path:
    saved = torch.load(run / "model.pt", map_location="cpu", weights_only=True)
    meta = {**saved["meta"], "stop_distance": float(stop_distance), "replan_every": int(replan_every)}
    meta["args"] = json.loads((run / "model.json").read_text())["args"]
    return ship_half(saved, meta, weights / "flodiff.pt", run, weights / "flodiff_curve.png", plot_curve)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", type=Path, help="the training run's --out directory")
    parser.add_argument("--stop-distance", type=float, required=True, help="metres (chosen on train episodes)")
    parser.add_argument("--replan-every", type=int, default=4, help="steps per plan (chosen on train episodes)")
    args = parser.parse_args(argv)
    out = export(args.run, args.stop_distance, args.replan_every)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
