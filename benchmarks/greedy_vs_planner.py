"""How often the cheap greedy follower (the env's expert_action label) takes the planning expert's action.

Usage: python benchmarks/greedy_vs_planner.py [--split val_seen_low] [--every 20]
Plays every N-th episode of the split twice: once driven by the planning ShortestPathExpert (counting the
steps where greedy_action would have chosen the same), once driven by greedy_action alone (its SR and steps).
"""

from __future__ import annotations

import argparse

from skena_bench.env import SkeNaEnv
from skena_bench.nav.expert import ShortestPathExpert, greedy_action


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", default="val_seen_low", help="a val split")
    parser.add_argument("--every", type=int, default=20, help="play every N-th episode")
    args = parser.parse_args()
    env = SkeNaEnv(split=args.split, renderer="fast", resolution=32)
    indices = range(0, len(env.dataset.split(args.split)), args.every)
    agree = total = 0
    successes, steps = [], []
    for driver in ("planner", "greedy"):
        for i in indices:
            env.reset(options={"episode_index": i})
            world = env.world

            def can_move(x0, y0, x1, y1, world=world):
                return not world.path_collides(x0, y0, x1, y1)

            planner = ShortestPathExpert(env.scene.navigability(), env.task, can_move=can_move)
            while True:
                greedy = greedy_action(env.geodesic, *env.position, env.yaw, env.task, can_move)
                if driver == "planner":
                    action = planner.act(env.geodesic, *env.position, env.yaw)
                    agree, total = agree + (action == greedy), total + 1
                else:
                    action = greedy
                _, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    break
            if driver == "greedy":
                successes.append(info["success"])
                steps.append(info["steps"])
    mean_steps = sum(steps) / len(steps)
    print(f"{len(indices)} episodes of {args.split}: greedy_action takes the planner's action on "
          f"{100 * agree / total:.1f} % of the planner's {total} steps; driving alone it reaches "
          f"{sum(successes):.0f} of {len(successes)} goals in {mean_steps:.1f} steps on average")  # fmt: skip


if __name__ == "__main__":
    main()
