"""A stopped (killed or halted) training run's files as its checkpoint has them, to commit and resume later.

    python -m skena_baselines.skenavigator.snapshot RUN

Rewrites ``RUN/log.csv`` from the rows in ``RUN/checkpoint.pt`` (a killed run's log may hold rows of updates after
its last checkpoint, which ``--resume`` does over), draws ``RUN/curve.png`` from them and prints where the run
stands: its phase, updates, samples, env steps, wall time and the last held-out evaluation.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from skena_baselines.skenavigator.train import LOG_FIELDS, plot_curve
from skena_baselines.training import Log

from skena_bench.errors import UserError


def snapshot(run: Path) -> dict:
    """Write ``run``'s log and curve from its checkpoint; returns the checkpoint's progress."""
    path = run / "checkpoint.pt"
    if not path.is_file():
        raise UserError(f"{path}: no checkpoint; give the --out directory of a training run")
    saved = torch.load(path, weights_only=False, map_location="cpu")
    rows = saved["log"]
    Log(run / "log.csv", LOG_FIELDS, rows)
    plot_curve(rows, run / "curve.png")
    progress = dict(saved["progress"])
    held = [r for r in rows if r.get("holdout_accuracy") not in ("", None)]
    progress["last_holdout"] = (
        {k: r for k, r in held[-1].items() if k.startswith("holdout_") or k == "update"} if held else {}
    )
    return progress


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="the run's --out directory")
    progress = snapshot(ap.parse_args(argv).run)
    for key, value in progress.items():
        print(f"{key}: {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
