"""Score a checkpoint on train episodes (never val), to choose its STOP rule: ``stop_threshold`` or plain sampling.

    python -m skena_baselines.skenavigator.probe RUN/model.pt --variant full --rule 0.35 --episodes 30

``--rule sample`` samples every action from the policy; a number STOPs when the STOP probability reaches it and
samples among the moves otherwise; ``distance:D`` (a checkpoint with the distance head, task v2) STOPs when the
predicted distance to the goal is at most D metres. Episodes are train indices ``--first`` to ``--first + episodes
- 1`` (50000 on: past the demonstration episodes), each reset with its index as the seed. Prints SR, SPL, steps, DTG
and the fraction of episodes that called STOP.
"""

from __future__ import annotations

import argparse

from skena_baselines.skenavigator.agent import (
    SkeNavigatorAgent,
    SkeNavigatorDepthAgent,
    SkeNavigatorMapAgent,
    SkeNavigatorRGBDAgent,
)
from skena_baselines.training import play_train_episodes

AGENTS = {"full": SkeNavigatorAgent, "map": SkeNavigatorMapAgent, "depth": SkeNavigatorDepthAgent,
          "rgbd": SkeNavigatorRGBDAgent}  # fmt: skip


def probe(checkpoint: str, variant: str, rule: str, episodes: int, first: int = 50000) -> dict[str, float]:
    agent = AGENTS[variant](checkpoint=checkpoint)
    if rule.startswith("distance:"):
        if not agent.config.distance_head:
            raise SystemExit(f"--rule {rule}: {checkpoint} has no distance head; give a STOP threshold or 'sample'")
        agent.stop_distance = float(rule.split(":", 1)[1])
    else:
        agent.stop_threshold = None if rule == "sample" else float(rule)
    return play_train_episodes(agent, episodes, first, renderer="tiny" if agent.rgb else "fast")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint", help="a model.pt of the trainer, or a shipped weights file")
    parser.add_argument("--variant", choices=list(AGENTS), default="full", help="the checkpoint's variant")
    parser.add_argument(
        "--rule",
        default="sample",
        help="'sample', a STOP threshold such as 0.35, or distance:D (the distance head's STOP)",
    )
    parser.add_argument("--episodes", type=int, default=30, help="train episodes to play")
    parser.add_argument("--first", type=int, default=50000, help="first train episode index")
    args = parser.parse_args(argv)
    scores = probe(args.checkpoint, args.variant, args.rule, args.episodes, args.first)
    print(f"{args.variant} rule {args.rule}: " + "  ".join(f"{k} {v:.3f}" for k, v in scores.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
