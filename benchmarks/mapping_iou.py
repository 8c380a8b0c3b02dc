"""Exploration-map quality and speed on expert walks: explored-area and obstacle IoU against the scene's truth.

Run: python benchmarks/mapping_iou.py [--episodes 20] [--split val_seen_low] [--resolution 128]
Targets: mean explored-area IoU >= 0.8, median update <= 1 ms per 128 px frame.

The shortest-path expert walks each of the split's first N episodes from the true
pose (as the oracle baseline does); every observation's depth and odometry pose
goes into an ``ExplorationMap``. The truth is ``visible_ground_truth``: the
scene's free and occupied cells of the obstacle slab that some frame's frustum
reached with a clear line of sight. Reported per episode and as means:
explored IoU (map explored vs true free seen), obstacle IoU (map obstacles vs
true occupied seen), and the obstacle precision and recall within one cell.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from skena_bench.env import SkeNaEnv
from skena_bench.nav.expert import ShortestPathExpert
from skena_bench.nav.mapping import ExplorationMap, MapConfig, fraction_near, iou, visible_ground_truth


def walk(env: SkeNaEnv, index: int, config: MapConfig) -> dict:
    """One expert episode mapped frame by frame; its IoUs and update times."""
    obs, _ = env.reset(options={"episode_index": index})
    world, task, episode = env.world, env.task, env.episode
    grid = env.scene.navigability(task.agent_radius, task.grid_cell, task.agent_height)
    expert = ShortestPathExpert(grid, task, can_move=lambda x0, y0, x1, y1: not world.path_collides(x0, y0, x1, y1))
    mapping = ExplorationMap(config)
    poses, times = [], []
    done = False
    while True:
        t0 = time.perf_counter()
        mapping.update(obs["depth"], obs["pose"])
        times.append(time.perf_counter() - t0)
        poses.append(np.asarray(obs["pose"], dtype=np.float64))
        if done:
            break
        obs, _, terminated, truncated, _ = env.step(expert.act(env.geodesic, *env.position, env.yaw))
        done = terminated or truncated
    free_seen, occupied_seen = visible_ground_truth(
        env.scene, episode.start_position, episode.start_heading, np.array(poses), config
    )
    return {
        "episode_id": episode.episode_id,
        "frames": len(poses),
        "explored_iou": iou(mapping.explored, free_seen),
        "obstacle_iou": iou(mapping.obstacles, occupied_seen),
        "obstacle_precision_1cell": fraction_near(mapping.obstacles, occupied_seen),
        "obstacle_recall_1cell": fraction_near(occupied_seen, mapping.obstacles),
        "update_ms": [1e3 * t for t in times],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20, help="the split's first N episodes")
    parser.add_argument("--split", default="val_seen_low", help="a val split")
    parser.add_argument("--resolution", type=int, default=128, help="depth image side, pixels")
    parser.add_argument("--out", default=None, help="also write the per-episode results to this JSON file")
    args = parser.parse_args()
    env = SkeNaEnv(split=args.split, renderer="fast", resolution=args.resolution)
    config = MapConfig(camera=env.task.camera)
    walk(env, 0, config)  # compiles the numba kernels and warms the caches before anything is timed
    results = []
    for i in range(args.episodes):
        r = walk(env, i, config)
        results.append(r)
        print(
            f"{r['episode_id']}: frames {r['frames']:3d}  explored IoU {r['explored_iou']:.3f}  "
            f"obstacle IoU {r['obstacle_iou']:.3f}  obstacle P/R@1cell "
            f"{r['obstacle_precision_1cell']:.3f}/{r['obstacle_recall_1cell']:.3f}",
            flush=True,
        )
    env.close()
    times = np.concatenate([r["update_ms"] for r in results])
    summary = {
        "split": args.split,
        "resolution": args.resolution,
        "episodes": len(results),
        "frames": int(times.size),
        "explored_iou_mean": float(np.mean([r["explored_iou"] for r in results])),
        "obstacle_iou_mean": float(np.mean([r["obstacle_iou"] for r in results])),
        "obstacle_precision_1cell_mean": float(np.mean([r["obstacle_precision_1cell"] for r in results])),
        "obstacle_recall_1cell_mean": float(np.mean([r["obstacle_recall_1cell"] for r in results])),
        "update_ms_median": float(np.median(times)),
        "update_ms_p90": float(np.percentile(times, 90)),
    }
    print(json.dumps(summary, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"summary": summary, "episodes": results}, f)


if __name__ == "__main__":
    main()
