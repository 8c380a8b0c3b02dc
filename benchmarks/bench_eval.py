"""Evaluation speed of every shipped agent, per batch and worker count, through the runner itself.

    python benchmarks/bench_eval.py [--agents random oracle skenavigator flodiff] [--batches 1 4 16]
                                    [--workers 1 2] [--episodes 32] [--max-steps 200] [--out docs/eval_speed.json]

Each cell is one ``run_eval`` of the split's first ``--episodes`` episodes, cut at ``--max-steps`` steps so that the
table takes minutes (a cut episode costs per step what a full one does); its steps per second are the steps the
records count over the run's wall time, start-up included (the agent's processes, their warm-up, the worlds), as a
user waits for it. Every cell of an agent must give the same records (the batch and the workers change the speed,
never the episodes), which the script checks. Writes the table as JSON (``--out``) and prints it as markdown, for
docs/speed.md. Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

from skena_bench.config import TaskConfig
from skena_bench.eval.config import EvalConfig, available_cores
from skena_bench.eval.runner import run_eval


def cell(agent: str, split: str, batch: int, workers: int, episodes: int, max_steps: int, out: Path):
    """(steps per second, wall seconds, steps, records without wall times) of one run."""
    config = EvalConfig(agent=agent, split=split, episodes=episodes, batch=batch, workers=workers,
                        task=TaskConfig(max_steps=max_steps), out=str(out), overwrite=True)  # fmt: skip
    t0 = time.perf_counter()
    results, _ = run_eval(config, progress=False)
    wall = time.perf_counter() - t0
    steps = sum(r["steps"] for r in results["episodes"])
    records = [{k: v for k, v in r.items() if k != "wall_time"} for r in results["episodes"]]
    return steps / wall, wall, steps, records, results["run"]["renderer"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", nargs="+", default=["random", "oracle", "skenavigator", "flodiff"])
    parser.add_argument("--split", default="val_unseen_high")
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 4, 16])
    parser.add_argument("--workers", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--episodes", type=int, default=32, help="episodes per cell")
    parser.add_argument("--max-steps", type=int, default=200, help="steps an episode is cut at")
    parser.add_argument("--out", help="write the table as JSON")
    args = parser.parse_args()

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for agent in args.agents:
            first = None
            for workers in args.workers:
                for batch in args.batches:
                    out = Path(tmp) / f"{agent}-{batch}-{workers}.json"
                    rate, wall, steps, records, renderer = cell(agent, args.split, batch, workers, args.episodes,
                                                                args.max_steps, out)  # fmt: skip
                    if first is None:
                        first = records
                    same = records == first
                    rows.append({"agent": agent, "batch": batch, "workers": workers, "steps": steps,
                                 "wall_s": round(wall, 2), "steps_per_s": round(rate, 1), "renderer": renderer,
                                 "records_identical": same})  # fmt: skip
                    note = "" if same else "  RECORDS DIFFER"
                    print(f"{agent:<14} batch {batch:>2}  workers {workers}: {rate:8.1f} steps/s "
                          f"({steps} steps in {wall:.1f} s){note}", flush=True)  # fmt: skip
    report = {
        "command": "python benchmarks/bench_eval.py "
        + " ".join(
            f"--{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}"
            for k, v in vars(args).items()
            if v is not None and k != "out"
        ),  # fmt: skip
        "machine": f"{platform.machine()}, {available_cores()} cores, {platform.platform()}",
        "split": args.split,
        "episodes": args.episodes,
        "max_steps": args.max_steps,
        "rows": rows,
    }
    print("\n| agent | workers | " + " | ".join(f"batch {b}" for b in args.batches) + " |")
    print("|---|---|" + "---|" * len(args.batches))
    for agent in args.agents:
        for workers in args.workers:
            rates = [r["steps_per_s"] for r in rows if r["agent"] == agent and r["workers"] == workers]
            print(f"| {agent} | {workers} | " + " | ".join(f"{x:.0f}" for x in rates) + " |")
    if any(not r["records_identical"] for r in rows):
        raise SystemExit("some cells gave other records than the agent's first cell: batching changed episodes")
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
