"""The Ray backend against the local one on the same episodes: wall time of each run, and that the records agree.

Each repeat runs the local backend, then the Ray backend as the command line does it (a Ray local to the run,
started and shut down inside it), then the Ray backend on a Ray started beforehand (so its time is the play
alone, without Ray's start-up). Every run plays the same episodes with the same workers; the script fails if
a Ray run's records differ from the local run's in anything but their wall time.

Run: python benchmarks/bench_ray_backend.py [--agent random] [--split val_seen_low] [--episodes 40] [--workers 2]
     [--renderer fast] [--repeats 2] [--out bench_ray.json]
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

from skena_bench.eval.runner import EvalConfig, run_eval, write_json_atomic

RUNS = ("local", "ray (started by the run)", "ray (already running)")


def timed_run(args: argparse.Namespace, backend: str, out: Path) -> tuple[float, list[dict]]:
    config = EvalConfig(agent=args.agent, split=args.split, episodes=args.episodes, workers=args.workers,
                        renderer=args.renderer, resolution=args.resolution, backend=backend, out=str(out),
                        overwrite=True)  # fmt: skip
    t0 = time.perf_counter()
    results, _ = run_eval(config, progress=False)
    seconds = time.perf_counter() - t0
    return seconds, [{k: v for k, v in r.items() if k != "wall_time"} for r in results["episodes"]]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent", default="random")
    parser.add_argument("--split", default="val_seen_low")
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--renderer", default="fast")
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=2, help="runs of each kind, interleaved")
    parser.add_argument("--out", help="also write the numbers as JSON")
    args = parser.parse_args()
    import ray

    times: dict[str, list[float]] = {name: [] for name in RUNS}
    with tempfile.TemporaryDirectory(prefix="bench-ray-") as tmp:
        for _ in range(args.repeats):
            seconds, reference = timed_run(args, "local", Path(tmp) / "local.json")
            times["local"].append(seconds)
            seconds, records = timed_run(args, "ray", Path(tmp) / "ray.json")
            times[RUNS[1]].append(seconds)
            assert records == reference, "the Ray backend's records differ from the local backend's"
            ray.init(address="local", num_cpus=args.workers, include_dashboard=False, logging_level=logging.WARNING)
            try:
                seconds, records = timed_run(args, "ray", Path(tmp) / "ray.json")
            finally:
                ray.shutdown()
            times[RUNS[2]].append(seconds)
            assert records == reference, "the Ray backend's records differ from the local backend's"
    print(f"{args.agent} on {args.split}: {args.episodes} episodes, {args.workers} workers, renderer {args.renderer} "
          f"at {args.resolution} px; {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}, "
          f"Python {platform.python_version()}, ray {ray.__version__}")  # fmt: skip
    print(f"{'backend':<26} {'median s':>9} {'episodes/s':>11}  runs (s)")
    for name in RUNS:
        median = statistics.median(times[name])
        runs = ", ".join(f"{t:.1f}" for t in times[name])
        print(f"{name:<26} {median:>9.1f} {args.episodes / median:>11.2f}  {runs}")
    print("records: identical to the local backend's in every run (but for wall_time)")
    if args.out:
        report = {"config": vars(args), "cpus": os.cpu_count(), "ray": ray.__version__, "seconds": times}
        print(f"wrote {write_json_atomic(report, Path(args.out))}")
    return 0


if __name__ == "__main__":  # the workers are spawned processes, which re-import this file
    sys.exit(main())
