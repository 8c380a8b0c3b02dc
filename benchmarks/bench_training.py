"""Training throughput on this machine, printed as Markdown tables.

1. Vector envs: env steps/s of 1, 2 and 4 envs for each backend of ``make_vec_env`` (sync, async, sb3, sb3-dummy),
   fast renderer, random moves (never STOP), automatic resets included, subprocess start-up excluded.
2. SB3 PPO: ``PPO.learn`` wall time per env step, the out-of-the-box ``"MultiInputPolicy"`` against the same policy
   with ``skena_policy_kwargs()``, with the parameter count and checkpoint size of each.

Every row is timed ``--repeats`` times and the fastest kept (the machine is shared). Episodes: ``split=None``, fresh
episodes in the 60 seen scenes, as a trainer would draw them. ``--episode-steps`` truncates them (``max_steps``); for
the PPO rows marked "expert-length", STOP is also taken as TURN_LEFT, so an untrained policy plays episodes of the
expert's average length (56 steps) instead of stopping after about four; "as played" rows leave the env alone.

Run: python benchmarks/bench_training.py [--only vec|ppo] [--vec-steps 1000] [--ppo-steps 512] [--repeats 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np

from skena_bench.config import TaskConfig
from skena_bench.core import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from skena_bench.scenes.procedural import cached_apartment
from skena_bench.vector import BACKENDS, make_vec_env

PPO_ROWS = [
    # policy, resolution, sketch size, envs, backend, episodes
    ("MultiInputPolicy", 128, 256, 1, "sb3-dummy", "as played"),
    ("skena_policy_kwargs", 128, 256, 1, "sb3-dummy", "as played"),
    ("MultiInputPolicy", 128, 256, 1, "sb3-dummy", "expert-length"),
    ("skena_policy_kwargs", 128, 256, 1, "sb3-dummy", "expert-length"),
    ("MultiInputPolicy", 64, 64, 1, "sb3-dummy", "as played"),
    ("skena_policy_kwargs", 64, 64, 1, "sb3-dummy", "as played"),
    ("skena_policy_kwargs", 64, 64, 2, "sb3", "as played"),
    ("MultiInputPolicy", 64, 64, 1, "sb3-dummy", "expert-length"),
    ("skena_policy_kwargs", 64, 64, 1, "sb3-dummy", "expert-length"),
    ("skena_policy_kwargs", 64, 64, 2, "sb3-dummy", "expert-length"),
    ("skena_policy_kwargs", 64, 64, 2, "sb3", "expert-length"),
]
"""The PPO table's rows."""


def arg(default, help: str, choices: tuple[str, ...] | None = None):
    """A field of Args with its ``--help`` line."""
    return field(default=default, metadata={"help": help, "choices": choices})


@dataclass(frozen=True)
class Args:
    only: str = arg("", "run only the 'vec' or the 'ppo' table (both when empty)", ("", "vec", "ppo"))
    backends: tuple[str, ...] = arg(tuple(BACKENDS), "vector-env backends to time", tuple(BACKENDS))
    env_counts: tuple[int, ...] = arg((1, 2, 4), "numbers of envs per vector env")
    resolutions: tuple[int, ...] = arg((64, 128), "depth image sizes (pixels) of the vector-env table")
    episode_steps: tuple[int, ...] = arg((56, 500), "max_steps of the vector-env table: the expert's mean, the default")
    vec_steps: int = arg(1000, "vector steps timed per vector-env row (each of its envs steps this often)")
    ppo_steps: int = arg(512, "env steps of PPO.learn per PPO row")
    ppo_rows: tuple[int, ...] = arg(tuple(range(len(PPO_ROWS))), "which rows of PPO_ROWS to time (0-based)")
    n_steps: int = arg(128, "PPO's rollout length per env (batch_size 64 and n_epochs 10 stay SB3's defaults)")
    torch_threads: int = arg(1, "torch threads; on a busy 2-core machine 2 make a batch-1 forward ~50x slower")
    repeats: int = arg(2, "timings per row; the fastest is kept")
    seed: int = arg(0, "seed of the envs, the actions and PPO")


EXPERT_STEPS = 56
"""The expert's average episode length on the train split (skena_bench.bench.bench_resets)."""


class StopAsTurn(gym.ActionWrapper):
    """STOP is taken as TURN_LEFT, so episodes run to max_steps whatever the policy does (a benchmark device)."""

    def action(self, action):
        return TURN_LEFT if int(action) == STOP else int(action)


def env_kwargs(resolution: int, max_steps: int, sketch_size: int = 256) -> dict:
    task = dataclasses.replace(TaskConfig(), max_steps=max_steps)
    return {"renderer": "fast", "resolution": resolution, "sketch_size": sketch_size, "task": task}


def time_vector_envs(num_envs: int, resolution: int, max_steps: int, args: Args) -> dict[str, float]:
    """Env steps/s (all envs together) of random moves for each backend, the best of ``args.repeats`` timings.

    The backends' vector envs live side by side and take turns, one timing each per round, so that a change in the
    machine's load reaches all of them alike. Each backend gets its own seeds: the in-process ones share this
    process's cache of recent scenes, and with the same seeds one would replay the scenes the other just built.
    """
    rng = np.random.default_rng(args.seed)
    moves = np.array([MOVE_FORWARD, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT])
    kwargs = env_kwargs(resolution, max_steps)
    vecs = {b: make_vec_env(num_envs, b, seed=args.seed + 1000 * k, **kwargs) for k, b in enumerate(args.backends)}
    for vec in vecs.values():
        vec.reset()
        for _ in range(20):  # warm up: numba's compiled ray caster loads in each worker
            vec.step(rng.choice(moves, num_envs))
    best = dict.fromkeys(vecs, 0.0)
    for _ in range(args.repeats):
        for backend, vec in vecs.items():
            t0 = time.perf_counter()
            for _ in range(args.vec_steps):
                vec.step(rng.choice(moves, num_envs))
            best[backend] = max(best[backend], num_envs * args.vec_steps / (time.perf_counter() - t0))
    for vec in vecs.values():
        vec.close()
    return best


def vector_table(args: Args) -> str:
    lines = [
        "| resolution | episode steps | backend | where | "
        + " | ".join(f"{n} env{'s' * (n > 1)}" for n in args.env_counts)
        + " |",
        "|---|---|---|---|" + "---|" * len(args.env_counts),
    ]
    for resolution in args.resolutions:
        for max_steps in args.episode_steps:
            rates = [time_vector_envs(n, resolution, max_steps, args) for n in args.env_counts]
            for backend in args.backends:
                where = "in process" if BACKENDS[backend].in_process else "subprocesses"
                cells = " | ".join(f"{r[backend]:,.0f}" for r in rates)
                lines.append(f"| {resolution} px | {max_steps} | {backend} | {where} | {cells} |")
                print(lines[-1], flush=True)
    return "\n".join(lines)


def time_ppo(policy: str, resolution: int, sketch_size: int, num_envs: int, backend: str, episodes: str, args: Args):
    """(env steps/s of PPO.learn, parameters, checkpoint MB, mean episode length), the fastest of the repeats."""
    from stable_baselines3 import PPO

    from skena_bench.sb3 import skena_policy_kwargs

    expert = episodes == "expert-length"
    kwargs = env_kwargs(resolution, EXPERT_STEPS if expert else 500, sketch_size)
    best = 0.0
    for _ in range(args.repeats):
        cached_apartment.cache_clear()  # every timing builds its scenes afresh, none inherits the last one's
        vec = make_vec_env(num_envs, backend, seed=args.seed, wrappers=[StopAsTurn] if expert else [], **kwargs)
        policy_kwargs = skena_policy_kwargs() if policy == "skena_policy_kwargs" else None
        model = PPO("MultiInputPolicy", vec, n_steps=args.n_steps, seed=args.seed, policy_kwargs=policy_kwargs)
        t0 = time.perf_counter()
        model.learn(args.ppo_steps)
        best = max(best, args.ppo_steps / (time.perf_counter() - t0))
        lengths = [e["l"] for e in model.ep_info_buffer]
        vec.close()
    parameters = sum(p.numel() for p in model.policy.parameters())
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "ppo.zip"
        model.save(path)
        megabytes = path.stat().st_size / 1e6
    return best, parameters, megabytes, float(np.mean(lengths)) if lengths else float("nan")


def ppo_table(args: Args) -> str:
    import torch

    torch.set_num_threads(args.torch_threads)
    columns = ["policy", "resolution", "sketch", "envs", "episodes", "PPO.learn steps/s", "parameters", "checkpoint"]
    lines = [f"| {' | '.join(columns)} | mean ep. length |", "|---" * (len(columns) + 1) + "|"]
    for policy, resolution, sketch_size, num_envs, backend, episodes in (PPO_ROWS[i] for i in args.ppo_rows):
        rate, parameters, megabytes, length = time_ppo(
            policy, resolution, sketch_size, num_envs, backend, episodes, args
        )
        name = '"MultiInputPolicy"' if policy == "MultiInputPolicy" else "`skena_policy_kwargs()`"
        lines.append(
            f"| {name} | {resolution} px | {sketch_size} px | {num_envs} {backend} | {episodes} | {rate:,.1f} "
            f"| {parameters / 1e6:.2f} M | {megabytes:.1f} MB | {length:.1f} |"
        )
        print(lines[-1], flush=True)
    return "\n".join(lines)


def parse_args() -> Args:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in dataclasses.fields(Args):
        many = isinstance(f.default, tuple)
        kind = type(f.default[0]) if many else type(f.default)
        parser.add_argument(f"--{f.name.replace('_', '-')}", type=kind, nargs="+" if many else None,
                            choices=f.metadata["choices"], default=f.default,
                            help=f"{f.metadata['help']} (default: {f.default})")  # fmt: skip
    return Args(**{k: tuple(v) if isinstance(v, list) else v for k, v in vars(parser.parse_args()).items()})


def main() -> None:
    args = parse_args()
    tables = []
    if args.only in ("", "vec"):
        tables.append(vector_table(args))
    if args.only in ("", "ppo"):
        tables.append(ppo_table(args))
    print("\n\n".join(tables))


if __name__ == "__main__":  # the subprocess backends spawn workers, which re-import this file
    main()
