"""Where the agent's physics and the geodesic grid disagree: a straight move PyBullet allows through cells the grid
calls non-navigable, which lets an agent come closer to the goal (by the grid's geodesic) than it walked.

    python benchmarks/grid_shortcut.py [--split val_seen_high] [--episode 280] [--reach 3.25]

From the episode's start it tries straight lines of 0.25 to ``--reach`` metres in 72 directions, keeps those
PyBullet finds collision-free (``World.path_collides``, what the env's forward move checks), and prints the one that
ends nearest the goal by the geodesic, with the grid cells it crosses that the navigability grid calls
non-navigable (their clearance against the agent's radius). docs/findings/README.md says what it found.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from skena_bench.env import SkeNaEnv


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--split", default="val_seen_high")
    parser.add_argument("--episode", type=int, default=280)
    parser.add_argument("--reach", type=float, default=3.25)
    args = parser.parse_args(argv)
    env = SkeNaEnv(split=args.split, renderer="fast")
    env.reset(options={"episode_index": args.episode})
    episode, field, world = env.episode, env.geodesic, env.world
    assert episode is not None and world is not None
    grid = field.grid
    (sx, sy), (gx, gy) = episode.start_position, episode.goal_position
    print(f"{episode.episode_id} in {episode.scene_id}: start ({sx:.2f}, {sy:.2f}), goal ({gx:.2f}, {gy:.2f}), "
          f"geodesic {episode.geodesic_distance:.2f} m, straight {math.hypot(gx - sx, gy - sy):.2f} m")  # fmt: skip
    best = (math.inf, 0.0, 0.0, 0.0)
    for r in np.arange(0.25, args.reach + 1e-9, 0.25):
        for angle in np.linspace(0, 2 * math.pi, 72, endpoint=False):
            x, y = sx + r * math.cos(angle), sy + r * math.sin(angle)
            if not world.path_collides(sx, sy, x, y):
                best = min(best, (field.distance(x, y), x, y, float(r)))
    d, x, y, r = best
    print(f"a straight collision-free move of {r:.2f} m reaches ({x:.2f}, {y:.2f}), {d:.2f} m from the goal: "
          f"{episode.geodesic_distance - d:.2f} m closer for {r:.2f} m walked")  # fmt: skip
    xs, ys = np.linspace(sx, x, 200), np.linspace(sy, y, 200)
    blocked = [(px, py) for px, py in zip(xs, ys) if not grid.is_navigable(px, py)]
    clearance = [float(grid.clearance[grid.to_cell(px, py)]) for px, py in blocked]
    if blocked:
        print(f"it crosses {len(blocked)} of 200 samples in cells the grid calls non-navigable, clearance "
              f"{min(clearance):.3f}-{max(clearance):.3f} m against the agent's radius {grid.radius} m")  # fmt: skip
    else:
        print("every sample of it lies in navigable cells")
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
