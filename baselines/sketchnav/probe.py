"""Probe sketchnav on train episodes (to choose its parameters) or val episodes (to draw its goal-error figure).

    python -m skena_baselines.sketchnav.probe --split train --style low --episodes 60 --set stop_radius=0.6
    python -m skena_baselines.sketchnav.probe --split val_unseen_high --episodes 400 --out runs/sketchnav/ge.json

Each episode is played in this process with the env's true goal kept aside (never shown to the agent) so that
the goal estimate's error can be measured at every step. ``--set`` overrides a field of ``SketchNavConfig``
(``stop_radius=0.5``) or of its parts (``belief.sigma=0.2``, ``planner.inflation=0.15``). Prints SR, SPL, the
goal error at steps 0, 25, 50, 100 and 200, and writes every episode's numbers with ``--out``.

    python -m skena_baselines.sketchnav.probe --measure-scale --style high --episodes 30 --seed 0

measures the belief's scale prior instead: each train sketch's marker distance in pixels over the start-goal
distance in metres (pixels per metre), its median and the spread of its log.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

STEPS = (0, 25, 50, 100, 200)


def configured(overrides: list[str]):
    from skena_baselines.sketchnav.agent import SketchNavConfig

    cfg = SketchNavConfig()
    for item in overrides:
        key, _, value = item.partition("=")
        parts = key.split(".")
        parsed = json.loads(value)
        if isinstance(parsed, list):
            parsed = tuple(parsed)
        if len(parts) == 1:
            cfg = dataclasses.replace(cfg, **{key: parsed})
        else:
            sub = getattr(cfg, parts[0])
            cfg = dataclasses.replace(cfg, **{parts[0]: dataclasses.replace(sub, **{parts[1]: parsed})})
    return cfg


def play(job: tuple[str, str | None, int, list[str], int, bool]) -> dict:
    split, style, index, overrides, seed, no_heading = job
    from skena_baselines.sketchnav.agent import SketchNavAgent

    from skena_bench.agents import EpisodeStart
    from skena_bench.env import SkeNaEnv

    cfg = configured(overrides)
    key = (split, style)
    if play.env_key != key:
        kw = {"sketch_style": style} if split == "train" else {}
        play.env = SkeNaEnv(split=split, renderer="fast", resolution=cfg.resolution, **kw)
        play.env_key = key
    env = play.env
    if split == "train":
        obs, info = env.reset(seed=seed + index)
    else:
        obs, info = env.reset(seed=seed + index, options={"episode_index": index})
    agent = SketchNavAgent(config=cfg)
    agent.reset(EpisodeStart(episode_id=env.episode.episode_id, seed=seed + index, task=env.task))
    goal = np.asarray(env.to_start_frame(*env.episode.goal_position))
    errors, t0 = [], time.perf_counter()
    done = False
    while not done:
        if no_heading:
            obs = {k: v for k, v in obs.items() if k != "sketch_heading"}
        action = agent.act(obs)
        g = agent.trace()["goal"][-1]
        errors.append(math.hypot(*(np.asarray(g) - goal)))
        obs, _, term, trunc, info = env.step(action)
        done = term or trunc
    wall = time.perf_counter() - t0
    return {"episode": env.episode.episode_id, "scene": env.episode.scene_id, "success": float(info["success"]),
            "spl": float(info["spl"]), "dtg": float(info["dtg"]), "d0": float(env.episode.geodesic_distance),
            "steps": len(errors), "collisions": int(info.get("collisions", 0)),
            "stopped": bool(term), "goal_error": {str(s): errors[min(s, len(errors) - 1)] for s in STEPS},
            "final_goal_error": errors[-1], "ms_per_step": 1000 * wall / len(errors)}  # fmt: skip


play.env_key = None


def measure_scale(style: str, episodes: int, seed: int) -> dict:
    from skena_bench.env import SkeNaEnv

    env = SkeNaEnv(split="train", renderer="fast", resolution=32, sketch_style=style)
    scales = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        size = obs["sketch"].shape[0]
        pixels = float(np.linalg.norm((obs["sketch_goal"] - obs["sketch_start"]) * size))
        scales.append(pixels / math.dist(env.episode.start_position, env.episode.goal_position))
    k = np.asarray(scales)
    return {
        "style": style,
        "episodes": episodes,
        "sketch_size": size,
        "median_px_per_m": float(np.median(k)),
        "mean_px_per_m": float(k.mean()),
        "cv": float(k.std() / k.mean()),
        "log_sd": float(np.log(k).std()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--split", default="train")
    ap.add_argument("--style", choices=["low", "high"], default=None, help="sketch style of train episodes")
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--first", type=int, default=0, help="index of the first episode")
    ap.add_argument("--seed", type=int, default=1000, help="train episodes are drawn by seed + index")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--no-heading", action="store_true", help="hide sketch_heading from the agent")
    ap.add_argument("--measure-scale", action="store_true", help="measure the scale prior on train sketches")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    if a.split == "train" and a.style is None:
        ap.error("--split train needs --style low or --style high")
    if a.measure_scale:
        print(json.dumps(measure_scale(a.style, a.episodes, a.seed)))
        return 0
    jobs = [(a.split, a.style, i, a.set, a.seed, a.no_heading) for i in range(a.first, a.first + a.episodes)]
    t0 = time.perf_counter()
    with mp.get_context("fork").Pool(a.workers) as pool:
        rows = []
        for row in pool.imap(play, jobs):
            rows.append(row)
            print(f"\r{len(rows)}/{len(jobs)}", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    sr = np.mean([r["success"] for r in rows])
    err = {s: np.median([r["goal_error"][str(s)] for r in rows]) for s in STEPS}
    summary = {"split": a.split, "style": a.style, "episodes": len(rows), "set": a.set, "no_heading": a.no_heading,
               "sr": float(100 * sr), "spl": float(100 * np.mean([r["spl"] for r in rows])),
               "stopped": float(np.mean([r["stopped"] for r in rows])),
               "median_goal_error": {str(k): float(v) for k, v in err.items()},
               "median_final_goal_error": float(np.median([r["final_goal_error"] for r in rows])),
               "ms_per_step": float(np.mean([r["ms_per_step"] for r in rows])),
               "wall_s": time.perf_counter() - t0}  # fmt: skip
    print(json.dumps(summary))
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps({"summary": summary, "episodes": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
