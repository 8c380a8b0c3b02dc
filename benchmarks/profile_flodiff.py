"""Where the shipped FloDiff agent's evaluation time goes, and why it re-plans so often.

Plays the first episodes of a val split with the shipped checkpoint in one process (no runner, no workers) and
reports, per step: the agent's time and the env's, how much of the agent's time is the condition encoder and
how much the DDPM sampling (one re-plan), how many steps re-plan, and how many forward moves were blocked by a
wall (every blocked forward move makes the agent re-plan at once). This is the measurement behind the model
card's note that the 30-minute evaluation target is not met.

Run: python benchmarks/profile_flodiff.py [--split val_unseen_low] [--episodes 3] [--max-steps 200]
"""

from __future__ import annotations

import argparse
import time

from skena_baselines.flodiff.agent import FORWARD, FloDiffAgent

from skena_bench.agents import EpisodeStart
from skena_bench.env import SkeNaEnv


class Timed:
    """Wraps a method: its calls and the seconds they took."""

    def __init__(self, fn):
        self.fn, self.calls, self.seconds = fn, 0, 0.0

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - start
            self.calls += 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--split", default="val_unseen_low")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--max-steps", type=int, default=200, help="cut each episode here (the task's is 500)")
    parser.add_argument("--renderer", default="fast", help="as leaderboard/run_flodiff.sh")
    args = parser.parse_args(argv)

    agent = FloDiffAgent()
    condition, sample = Timed(agent._condition), Timed(agent.net.sample)  # the frame's token and the condition
    agent._condition, agent.net.sample = condition, sample
    env = SkeNaEnv(split=args.split, renderer=args.renderer, resolution=agent.resolution, sketch_size=agent.sketch_size)
    agent_s = env_s = 0.0
    steps = forwards = blocked = 0
    for i in range(args.episodes):
        obs, _ = env.reset(options={"episode_index": i})
        agent.reset(EpisodeStart(episode_id=env.episode.episode_id, seed=i, task=env.task))
        for _ in range(args.max_steps):
            start = time.perf_counter()
            action = agent.act(obs)
            agent_s += time.perf_counter() - start
            start = time.perf_counter()
            obs, _, terminated, truncated, info = env.step(action)
            env_s += time.perf_counter() - start
            steps += 1
            forwards += action == FORWARD
            blocked += action == FORWARD and bool(info["collided"])
            if terminated or truncated:
                break
    env.close()
    ms = 1000.0 / steps
    print(f"{args.episodes} episodes of {args.split}, {steps} steps ({args.renderer} renderer, one process)")
    print(f"agent {agent_s * ms:.2f} ms/step, env {env_s * ms:.2f} ms/step")
    each = 1000 * condition.seconds / max(condition.calls, 1)
    print(f"condition encoder: {condition.calls} calls, {each:.2f} ms each")
    print(f"re-plans (DDPM sampling): {sample.calls} calls ({100 * sample.calls / steps:.0f} % of steps), "
          f"{1000 * sample.seconds / max(sample.calls, 1):.2f} ms each")  # fmt: skip
    print(f"forward moves: {forwards} ({100 * forwards / steps:.0f} % of steps), blocked by a wall: {blocked} "
          f"({100 * blocked / max(forwards, 1):.0f} % of them)")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
