"""Record what every shipped agent did in a few committed episodes, actions included: the behavioural fixture.

    python benchmarks/record_behaviour.py [--agents skenavigator flodiff ...]   # writes tests/data/behaviour/
    python benchmarks/record_behaviour.py --check [--agents ...]                # replays, compares, writes nothing

An agent's identity on the leaderboard is its name, declared version and checkpoint sha256, not the bytes of its
source file; ``tests/test_behaviour.py`` holds the shipped agents to that by replaying what this script recorded.
Per agent (``CASES``: the agent and one committed results file), it picks ``EPISODES`` episodes of its committed
results file (``leaderboard/results/...``, ``CASES``) that took at most ``MAX_STEPS`` actions (so the test stays
quick; a success and a failure among them where the file has both), replays them with the run's dataset (an embedded
one, by name), task version, seed, renderer and sizes (the file's run block) through the runner's ``play_episode``,
and writes ``tests/data/behaviour/<agent>.json``: the settings, and per episode its id, index, seed, the record's
``COMPARED`` fields and the actions (one digit an action: 0 STOP, 1 forward, 2 left, 3 right).

It refuses to write a fixture that disagrees with the committed results: rerun the results first (a new version or
new weights), then this. The agent plays in this process here (the runner gives it one of its own; the observations
are the same), which the test does too."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "leaderboard" / "results"
FIXTURES = ROOT / "tests" / "data" / "behaviour"
CASES = {
    "random": "v3/random_val_seen_high.json",
    "oracle": "v3/oracle_val_seen_low.json",
    "skenavigator": "skenavigator_val_unseen_high.json",
    "skenavigator-map": "skenavigator-map_val_unseen_low.json",
    "skenavigator-depth": "skenavigator-depth_val_seen_high.json",
    "skenavigator-rgbd": "skenavigator-rgbd_val_seen_low.json",
    "flodiff": "flodiff_val_unseen_low.json",
    "sketchnav": "v3/sketchnav_val_unseen_high.json",
}
"""Each shipped agent and the committed results file (under ``leaderboard/results``) it replays, so that the eight
agents cover the four splits and both datasets: the learned agents' on sor-procedural-v2 (task v1, the data of
their weights), the others' on sor-procedural-v3 (task v2)."""
EPISODES = 5
"""Episodes replayed per agent."""
MAX_STEPS = 120
"""Only episodes of at most this many actions are picked (most learned episodes run to the 500-step limit)."""
COMPARED = ("steps", "success", "path_length", "dtg", "collisions", "called_stop", "error")
"""The record's fields a replay must reproduce (with the actions), numbers to 1e-9 relative."""


def results_path(agent: str) -> Path:
    """The committed results file ``agent`` replays (a real run, not a sketch-shuffle control)."""
    return RESULTS / CASES[agent]


def settings_of(results: dict[str, Any]) -> dict[str, Any]:
    """The settings a results file's episodes were played with, as the fixture records them."""
    run, config = results["run"], results["task"]["config"]
    return {
        "data": results["dataset"]["version"],
        "task_version": results["task"]["version"],
        "split": results["split"],
        "seed": run["seed"],
        "renderer": run["renderer"],
        "resolution": run["resolution"],
        "sketch_size": run["sketch_size"],
        "rgb": config["rgb"],
    }


def pick(records: list[dict[str, Any]], n: int = EPISODES, max_steps: int = MAX_STEPS) -> list[int]:
    """Indices of ``n`` records (the first in index order) of at most ``max_steps`` actions and no error, with a
    success and a failure among them where the short records have both."""
    short = sorted((r for r in records if r["steps"] <= max_steps and r["error"] is None), key=lambda r: r["index"])
    chosen = short[:n]
    for outcome in (1.0, 0.0):  # at most one of the two is missing: the last chosen has the other outcome
        missing = next((r for r in short if r["success"] == outcome), None)
        if chosen and missing is not None and all(r["success"] != outcome for r in chosen):
            chosen[-1] = missing
    return sorted(r["index"] for r in chosen)


class _Recording:
    """An agent that keeps the actions it returns, episode by episode."""

    def __init__(self, agent: Any):
        self.agent = agent
        self.actions: list[int] = []

    def reset(self, start: Any) -> None:
        self.actions = []
        self.agent.reset(start)

    def act(self, observation: dict[str, Any]) -> int:
        action = self.agent.act(observation)
        self.actions.append(int(action))
        return action


def replay(agent: str, settings: dict[str, Any], indices: list[int], checkpoint: str | None = None) -> list[dict]:
    """Play split episodes ``indices`` with ``agent`` (its shipped weights, or ``checkpoint``) at ``settings``, as the
    runner plays a worker's quota (one agent for all, seed ``seed + index``); per episode its id, index, seed, the
    ``COMPARED`` fields and the actions as a string of digits."""
    from skena_bench.agents import make_agent
    from skena_bench.env import SkeNaEnv
    from skena_bench.eval.episodes import play_episode

    env = SkeNaEnv(split=settings["split"], data=settings["data"], task_version=settings["task_version"],
                   renderer=settings["renderer"], resolution=settings["resolution"],
                   sketch_size=settings["sketch_size"], rgb=settings["rgb"])  # fmt: skip
    try:
        made, info = make_agent(agent, checkpoint)
        recording = _Recording(made)
        out = []
        for index in indices:
            seed = settings["seed"] + index
            record = play_episode(env, recording, info, index, seed)
            out.append({"episode_id": record["episode_id"], "index": index, "seed": seed,
                        **{key: record[key] for key in COMPARED},
                        "actions": "".join(map(str, recording.actions))})  # fmt: skip
        return out
    finally:
        env.close()


def difference(expected: dict[str, Any], found: dict[str, Any], against: str = "the fixture's") -> str | None:
    """How a replayed episode ``found`` differs from ``expected`` (``against`` names it): the first differing action
    (where both have actions), then the ``COMPARED`` fields; None when it is the same."""
    a, b = expected.get("actions"), found.get("actions")
    if a is not None and b is not None and a != b:
        step = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
        return (f"episode {expected['episode_id']}: action {step + 1} is {b[step:step + 1] or 'none'} "
                f"({len(b)} actions), {against} {a[step:step + 1] or 'none'} ({len(a)} actions)")  # fmt: skip
    for key in ("episode_id", "index", "seed", *COMPARED):
        x, y = expected[key], found[key]
        numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (x, y))
        if not (math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-9) if numbers else x == y):
            return f"episode {expected['episode_id']}: {key} is {y!r}, {against} {x!r}"
    return None


def committed_difference(fixture: dict[str, Any]) -> str | None:
    """Where a fixture disagrees with the committed results file it names (its settings, agent and records);
    None when it agrees."""
    path = ROOT / fixture["results"]
    results = json.loads(path.read_text())
    if settings_of(results) != fixture["settings"]:
        return f"{path.name} was played with {settings_of(results)}, the fixture with {fixture['settings']}"
    agent = results["agent"]
    for key in ("name", "version", "checkpoint_sha256"):
        if agent[key] != fixture[key]:
            return f"{path.name}'s agent {key} is {agent[key]!r}, the fixture's {fixture[key]!r}"
    by_index = {r["index"]: r for r in results["episodes"]}
    for episode in fixture["episodes"]:
        record = by_index.get(episode["index"])
        if record is None:
            return f"{path.name} has no record of episode index {episode['index']}"
        found = difference(record, episode, against=f"{path.name}'s")
        if found:
            return found
        if len(episode["actions"]) != record["steps"]:
            return f"episode {episode['episode_id']}: {len(episode['actions'])} actions for {record['steps']} steps"
    return None


def record(agent: str) -> dict[str, Any]:
    """The fixture of ``agent``: its committed episodes picked, replayed now."""
    path = results_path(agent)
    results = json.loads(path.read_text())
    settings = settings_of(results)
    episodes = replay(agent, settings, pick(results["episodes"]))
    return {
        "agent": agent,
        "name": results["agent"]["name"],
        "version": results["agent"]["version"],
        "checkpoint_sha256": results["agent"]["checkpoint_sha256"],
        "results": str(path.relative_to(ROOT)),
        "settings": settings,
        "episodes": episodes,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agents", nargs="+", choices=list(CASES), default=list(CASES))
    parser.add_argument("--check", action="store_true", help="replay the fixtures and compare; write nothing")
    args = parser.parse_args(argv)
    failed = 0
    for agent in args.agents:
        t0 = time.perf_counter()
        target = FIXTURES / f"{agent}.json"
        if args.check:
            fixture = json.loads(target.read_text())
            found = replay(agent, fixture["settings"], [e["index"] for e in fixture["episodes"]])
            problems = [d for e, f in zip(fixture["episodes"], found) if (d := difference(e, f))]
            problems += [d] if (d := committed_difference(fixture)) else []
            print(f"{agent}: {'; '.join(problems) or 'the same'} ({time.perf_counter() - t0:.1f} s)", flush=True)
            failed += bool(problems)
            continue
        fixture = record(agent)
        problem = committed_difference(fixture)
        if problem:
            print(f"{agent}: not written, the replay disagrees with the committed results: {problem}", flush=True)
            failed += 1
            continue
        FIXTURES.mkdir(parents=True, exist_ok=True)
        target.write_text(json.dumps(fixture, indent=1) + "\n")
        steps = sum(e["steps"] for e in fixture["episodes"])
        print(f"wrote {target.relative_to(ROOT)}: {len(fixture['episodes'])} episodes, {steps} actions "
              f"({time.perf_counter() - t0:.1f} s)", flush=True)  # fmt: skip
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
