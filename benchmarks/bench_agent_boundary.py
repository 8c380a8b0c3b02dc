"""What the agent's process boundary costs per step: an agent played in the env's process against the same
agent behind ``AgentProcess`` (its own process, observations over a pipe), on the same episodes and actions.

    python benchmarks/bench_agent_boundary.py [--agent skenavigator] [--episodes 6] [--steps 150] [--batch 1]

Prints the median ms per step (env step + agent call) over --repeats alternating rounds, both ways, and the
overhead in percent; the target (issues 21, 23) is under 10 % for SkeNavigator with the batched path (``--batch``:
episodes played K at a time in lockstep, one round trip over the pipe for K steps). Both processes get one BLAS thread,
as the runner's workers and agent processes do (``agent_process.blas_threads``). Both ways play identical
actions (the agent is seeded by the episode), which the script checks, so the difference is the boundary
alone. Run it on an otherwise idle machine: each step wakes the other process, and on busy cores that wake-up
waits for the scheduler.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as in the runner's worker (before numpy is imported)
import json
import statistics
import time

from skena_bench.agents import EpisodeStart, make_agent
from skena_bench.env import SkeNaEnv
from skena_bench.eval.agent_process import AgentProcess, blank_observation
from skena_bench.eval.batching import batched
from skena_bench.eval.episodes import InProcess


def play(agent, envs: list[SkeNaEnv], episodes: int, steps: int) -> tuple[float, int, list[int]]:
    """(seconds, steps played, actions) for ``episodes`` episodes of at most ``steps`` steps, ``len(envs)`` at a time
    in lockstep through the batched calls (``skena_bench.eval.batching``), as a runner's worker plays them."""
    actions, played, queue = [], 0, list(range(episodes))
    obs: dict[int, dict] = {}
    t0 = time.perf_counter()
    while queue or obs:
        starts = {}
        for k, env in enumerate(envs):
            if k not in obs and queue:
                index = queue.pop(0)
                obs[k], _ = env.reset(options={"episode_index": index})
                starts[k] = EpisodeStart(episode_id=env.episode.episode_id, seed=index, task=env.task)
        if starts:
            agent.reset_batch(starts)
        replies = agent.act_batch(dict(obs))
        for k, (kind, action) in zip(list(obs), replies):
            assert kind == "ok", (kind, action)
            actions.append(action)
            o, _, terminated, truncated, _ = envs[k].step(action)
            played += 1
            if terminated or truncated or envs[k].measure.steps >= steps:
                del obs[k]
            else:
                obs[k] = o
    return time.perf_counter() - t0, played, actions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agent", default="skenavigator", help="a registered, unprivileged agent")
    parser.add_argument("--split", default="val_unseen_high")
    parser.add_argument("--episodes", type=int, default=6, help="episodes per way")
    parser.add_argument("--steps", type=int, default=150, help="at most this many steps per episode")
    parser.add_argument("--renderer", default="fast", help="the env's renderer (fast: the boundary shows most)")
    parser.add_argument("--repeats", type=int, default=3, help="rounds of both ways; the medians are compared")
    parser.add_argument("--batch", type=int, default=1, help="episodes played at once in lockstep (eval --batch)")
    parser.add_argument("--out", help="also write the numbers as JSON")
    args = parser.parse_args()

    made, _ = make_agent(args.agent)
    local = InProcess(batched(made, lambda: make_agent(args.agent)[0]))
    sizes = {
        "resolution": getattr(made, "resolution", None) or 128,
        "sketch_size": getattr(made, "sketch_size", None) or 256,
    }
    envs = [SkeNaEnv(split=args.split, renderer=args.renderer, **sizes) for _ in range(args.batch)]
    env = envs[0]
    warm = (EpisodeStart(episode_id="warm-up", seed=0, task=env.task), blank_observation(env.observation_space))
    local.reset_batch({0: warm[0]})
    local.act_batch({0: warm[1]})
    remote = AgentProcess(args.agent, warmup=warm)
    try:
        play(local, envs, args.batch, 20)  # the envs' first world and caches, for both ways alike
        times: dict[str, list[float]] = {"in": [], "out": []}
        for _ in range(args.repeats):  # the ways alternate, so a busy moment of the machine hits both
            inside, n_in, a_in = play(local, envs, args.episodes, args.steps)
            across, n_out, a_out = play(remote, envs, args.episodes, args.steps)
            if a_in != a_out:
                raise SystemExit("the two ways played different actions; the comparison is void")
            times["in"].append(inside)
            times["out"].append(across)
    finally:
        remote.close()
        for env in envs:
            env.close()
    ms_in, ms_out = (1e3 * statistics.median(times[way]) / n_in for way in ("in", "out"))
    report = {
        "agent": args.agent,
        "renderer": args.renderer,
        "batch": args.batch,
        **sizes,
        "steps": n_in,
        "ms_per_step_in_process": round(ms_in, 3),
        "ms_per_step_own_process": round(ms_out, 3),
        "overhead_percent": round(100 * (ms_out - ms_in) / ms_in, 1),
    }
    print(f"{args.agent} on {args.split}, {n_in} steps, batch {args.batch} ({args.renderer} renderer, "
          f"{sizes['resolution']} px): "
          f"{ms_in:.2f} ms/step in the env's process, {ms_out:.2f} ms/step in its own process: "
          f"{report['overhead_percent']:+.1f} %")  # fmt: skip
    if args.out:
        with open(args.out, "w") as f:
            json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()
