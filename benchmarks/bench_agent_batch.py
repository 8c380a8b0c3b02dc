"""What batching saves the learned agents: milliseconds of agent time per step, one episode at a time and K at once.

    python benchmarks/bench_agent_batch.py [--agents skenavigator flodiff] [--batches 1 4 16] [--episodes 24]

Per agent it plays the first ``--episodes`` episodes of ``--split`` (fast renderer), each cut at ``--steps``: one at a
time through ``reset`` / ``act``, then through ``reset_batch`` / ``act_batch`` in K slots for every K of
``--batches``, a slot refilled with the next episode when its episode ends, as a batching runner does. Only the
agent's calls are timed, in CPU time (not the env's steps, nor other work on the machine): the table gives the
agent's milliseconds per step of an episode (a call's time over the slots it serves). Each way plays the episodes
once untimed, so one-off costs (FloDiff's traces, one per batch size it meets) stay out, then ``--repeat`` times
timed, the fastest pass counting (the least disturbed by other work). The last column says whether every episode
took the same actions as one at a time, which the batched protocol promises. An agent without ``act_batch`` (an
older checkout: ``PYTHONPATH=OLD python benchmarks/bench_agent_batch.py``) gets the one-at-a-time row only: the
baseline.

One thread, as in the runner's agent process.
"""

from __future__ import annotations

import argparse
import time
from functools import partial
from typing import Any

from skena_bench.agents import EpisodeStart, make_agent
from skena_bench.env import SkeNaEnv


def begin(env: SkeNaEnv, index: int) -> tuple[dict[str, Any], EpisodeStart]:
    obs, _ = env.reset(options={"episode_index": index})
    assert env.episode is not None
    return obs, EpisodeStart(episode_id=env.episode.episode_id, seed=index, task=env.task)


def one_at_a_time(agent: Any, env: SkeNaEnv, episodes: int, steps: int) -> tuple[float, int, list[str]]:
    """(seconds in the agent, steps, actions per episode) of the episodes played one by one."""
    seconds, taken, out = 0.0, 0, []
    for index in range(episodes):
        obs, start = begin(env, index)
        agent.reset(start)
        actions = ""
        while len(actions) < steps:
            t0 = time.process_time()
            action = agent.act(obs)
            seconds += time.process_time() - t0
            actions += str(action)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
        taken += len(actions)
        out.append(actions)
    return seconds, taken, out


def batched(agent: Any, envs: list[SkeNaEnv], episodes: int, steps: int) -> tuple[float, int, list[str]]:
    """The same in ``len(envs)`` slots through ``reset_batch`` / ``act_batch``, a slot refilled when it ends."""
    queue, playing, out = list(range(episodes)), {}, {}
    seconds = 0.0

    def refill(slots: list[int]) -> None:
        nonlocal seconds
        starts = {}
        for slot in slots:
            index = queue.pop(0)
            obs, starts[slot] = begin(envs[slot], index)
            playing[slot] = [index, obs, ""]
        t0 = time.process_time()
        agent.reset_batch(starts)
        seconds += time.process_time() - t0

    refill(list(range(min(len(envs), episodes))))
    while playing:
        t0 = time.process_time()
        actions = agent.act_batch({slot: entry[1] for slot, entry in playing.items()})
        seconds += time.process_time() - t0
        ended = []
        for (slot, entry), action in zip(list(playing.items()), actions):
            entry[2] += str(action)
            entry[1], _, terminated, truncated, _ = envs[slot].step(action)
            if terminated or truncated or len(entry[2]) == steps:
                ended.append(slot)
        for slot in ended:
            index, _, played = playing.pop(slot)
            out[index] = played
        if ended and queue:
            refill(ended[: len(queue)])
    return seconds, sum(len(a) for a in out.values()), [out[i] for i in range(episodes)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agents", nargs="+", default=["skenavigator", "flodiff"])
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 4, 16], help="K; 1 is act_batch in one slot")
    parser.add_argument("--split", default="val_unseen_low")
    parser.add_argument("--episodes", type=int, default=24)
    parser.add_argument("--steps", type=int, default=50, help="cut each episode here (the task's is 500)")
    parser.add_argument("--repeat", type=int, default=3, help="timed passes; the fastest counts")
    args = parser.parse_args(argv)
    print(f"{args.episodes} episodes of {args.split} cut at {args.steps} steps; agent milliseconds per step")
    print(f"{'agent':<14} {'play':<18} {'steps':>6} {'ms/step':>8} {'speed-up':>8}  same actions")
    for name in args.agents:
        agent, _ = make_agent(name)
        settings = {"split": args.split, "renderer": "fast", "resolution": agent.resolution,
                    "sketch_size": agent.sketch_size, "rgb": bool(getattr(agent, "rgb", False))}  # fmt: skip
        ways = [("one at a time", partial(one_at_a_time, agent, SkeNaEnv(**settings)))]
        if hasattr(agent, "act_batch"):
            ways += [(f"act_batch, K={k}", partial(batched, agent, [SkeNaEnv(**settings) for _ in range(k)]))
                     for k in args.batches]  # fmt: skip
        base = reference = None
        for label, play in ways:
            play(args.episodes, args.steps)  # the warm-up pass
            passes = [play(args.episodes, args.steps) for _ in range(args.repeat)]
            seconds, taken, actions = min(passes, key=lambda p: p[0])
            ms = 1000 * seconds / taken
            base, reference = base or ms, reference or actions
            same = actions == reference
            print(f"{name:<14} {label:<18} {taken:>6} {ms:>8.2f} {base / ms:>7.1f}x  {same}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
