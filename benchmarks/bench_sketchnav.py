"""sketchnav's time per step: the agent's own act() calls over whole episodes, against the 10 ms target.

    python benchmarks/bench_sketchnav.py [--splits val_seen_low val_unseen_high] [--episodes 20] [--out FILE]

Plays the first ``--episodes`` episodes of each split to their end (the fast renderer, the agent's 64-px depth)
in this process, on one thread as in the runner's agent process, and times every act() in CPU time (so the env's
steps and other work on the machine stay out). Prints, per split and over all, the mean, the median, the 95th and
99th percentiles and the largest call in milliseconds; the mean is what the target is about (the look around's
fits and the re-plans are spread over the steps between them); the tail says what a single step can cost.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--splits", nargs="+", default=["val_seen_low", "val_seen_high", "val_unseen_low", "val_unseen_high"]
    )
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--out", type=Path, help="write the table as JSON here too")
    a = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from skena_baselines.sketchnav.agent import SketchNavAgent

    from skena_bench.agents import EpisodeStart
    from skena_bench.env import SkeNaEnv

    agent = SketchNavAgent()
    rows, every = {}, []
    for split in a.splits:
        env = SkeNaEnv(split=split, renderer="fast", resolution=agent.resolution)
        times = []
        for index in range(a.episodes):
            obs, _ = env.reset(options={"episode_index": index})
            agent.reset(EpisodeStart(episode_id=env.episode.episode_id, seed=index, task=env.task))
            done = False
            while not done:
                t0 = time.process_time()
                action = agent.act(obs)
                times.append(time.process_time() - t0)
                obs, _, terminated, truncated, _ = env.step(action)
                done = terminated or truncated
        env.close()
        ms = 1000 * np.asarray(times)
        every.append(ms)
        rows[split] = ms
    rows["all"] = np.concatenate(every)
    table = {}
    print(f"{'split':<16} {'steps':>7} {'mean':>6} {'p50':>6} {'p95':>6} {'p99':>6} {'max':>7}  ms per act()")
    for split, ms in rows.items():
        p50, p95, p99 = np.percentile(ms, [50, 95, 99])
        table[split] = {"steps": int(len(ms)), "mean_ms": float(ms.mean()), "p50_ms": float(p50),
                        "p95_ms": float(p95), "p99_ms": float(p99), "max_ms": float(ms.max())}  # fmt: skip
        print(f"{split:<16} {len(ms):>7} {ms.mean():>6.2f} {p50:>6.2f} {p95:>6.2f} {p99:>6.2f} {ms.max():>7.1f}")
    verdict = "met" if table["all"]["mean_ms"] <= 10.0 else "NOT met"
    print(f"target: at most 10 ms per step on average: {verdict}")
    if a.out:
        a.out.write_text(json.dumps({"episodes_per_split": a.episodes, "splits": table}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
