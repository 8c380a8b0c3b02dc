"""Score a FloDiff checkpoint on train episodes (never val), to choose its STOP distance and re-planning interval.

    python -m skena_baselines.flodiff.probe RUN/model.pt --stop-distance 0.75 --episodes 30

The agent STOPs when its distance head's estimate is at most ``--stop-distance`` metres. Episodes are train
indices ``--first`` .. ``--first + episodes - 1`` (50000 on: past the demonstration episodes), each reset with its
index as the seed, under the checkpoint's task version (task v2 for one trained with ``--task-version 2``). Prints
SR, SPL, steps, DTG and the fraction of episodes that called STOP.
"""

from __future__ import annotations

import argparse

from skena_baselines.flodiff.agent import FloDiffAgent
from skena_baselines.training import play_train_episodes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint", help="a model.pt of the trainer, or a shipped weights file")
    parser.add_argument("--stop-distance", type=float, nargs="+", default=[1.0], help="metres; several to compare")
    parser.add_argument("--replan-every", type=int, default=FloDiffAgent.replan_every, help="steps per plan")
    parser.add_argument("--episodes", type=int, default=30, help="train episodes to play")
    parser.add_argument("--first", type=int, default=50000, help="first train episode index")
    args = parser.parse_args(argv)
    agent = FloDiffAgent(checkpoint=args.checkpoint)
    agent.replan_every = args.replan_every
    for distance in args.stop_distance:
        agent.stop_distance = distance
        scores = play_train_episodes(agent, args.episodes, args.first)
        print(f"stop distance {distance} m, re-plan every {args.replan_every}: "
              + "  ".join(f"{k} {v:.3f}" for k, v in scores.items()), flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
