"""Random play over the train split, both sketch styles, to show that no reset or step raises.

Usage: python benchmarks/stress_train_split.py [--steps 100000] [--resolution 32] [--seed 0]
Prints the steps, episodes, train episodes replaced because their sketch failed the checks, and steps/s.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from tqdm import tqdm

from skena_bench.env import SkeNaEnv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000, help="random-policy steps in all")
    parser.add_argument("--resolution", type=int, default=32, help="depth size (the fast renderer)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the env and the actions")
    args = parser.parse_args()
    env = SkeNaEnv(split="train", renderer="fast", resolution=args.resolution, sketch_style="random")
    rng = np.random.default_rng(args.seed)
    env.reset(seed=args.seed)
    episodes, t0 = 1, time.perf_counter()
    for _ in tqdm(range(args.steps), unit="step"):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(4)))
        if terminated or truncated:
            env.reset()
            episodes += 1
    seconds = time.perf_counter() - t0
    print(f"{args.steps} random steps, {episodes} train episodes (both styles), no exception; "
          f"{env.train_sketch_replacements} episodes replaced because their sketch failed the checks; "
          f"{args.steps / seconds:.0f} steps/s")  # fmt: skip


if __name__ == "__main__":
    main()
