"""How closely the embree renderer agrees with PyBullet's TinyRenderer, on box scenes and on the same scenes as meshes.

For each seed, procedural apartment ``generate_apartment(seed)`` (boxes) and ``mesh_scene`` of it (the
same boxes as triangle meshes, plus a floor mesh) are rendered by both renderers at random navigable
poses (a navigable cell of the scene's grid, a uniform heading), at every resolution asked for; so is
the first seed's mesh scene subdivided to >= 100k triangles (``dense_mesh_scene``, the scene
``skena-bench bench --mesh-scene`` times).
Depth: the fraction of pixels within 3 cm of the TinyRenderer's, over all poses and at the worst pose.
RGB: the fraction of pixels whose channels are all within one grey level of the TinyRenderer's, of all
pixels and of those that do not see a floor (a mesh scene's floor mesh lies on the floor slabs the world
adds under its rooms, and the two renderers settle that tie differently).

Usage: python benchmarks/validate_embree_renderer.py [--seeds 0 1 2 3 4] [--poses 40] [--resolutions 64 128]
       [--scene-files SCENE.json.gz ...]   (also imported scenes, from `skena-bench scenes import`)
Exit status 1 when a row has fewer than 98 % of its depth pixels within 3 cm.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from skena_bench.bench import dense_mesh_scene
from skena_bench.config import TaskConfig
from skena_bench.scenes.meshes import mesh_scene
from skena_bench.scenes.procedural import generate_apartment
from skena_bench.sim.camera import TinyCamera
from skena_bench.sim.embree_render import EmbreeCamera, scene_triangles
from skena_bench.sim.world import World

TARGET = 0.98
STATS = ("depth", "median", "rgb", "rgb_off_floor")


def compare(scene, resolutions: list[int], poses: int, rng: np.random.Generator) -> dict[int, dict[str, list]]:
    """Per resolution: each pose's fraction of depth pixels within 3 cm, its |depth difference| values' median,
    its fraction of RGB pixels within one level, and that fraction among the pixels that see no floor."""
    task = TaskConfig()
    world = World(scene, task)
    cameras = {}
    for r in resolutions:
        camera = task.with_resolution(r).camera
        cameras[r] = (TinyCamera(world, camera), EmbreeCamera(world, camera))
    grid = scene.navigability(task.agent_radius, task.grid_cell, task.agent_height)
    free = np.argwhere(grid.navigable)
    floor = np.append(scene_triangles(scene).labels == "floor", False)  # the last: rays that hit nothing
    out = {r: {key: [] for key in STATS} for r in resolutions}
    for _ in range(poses):
        row, col = free[rng.integers(len(free))]
        x, y = (float(v) for v in grid.to_world(row, col))
        yaw = float(rng.uniform(-np.pi, np.pi))
        for r, (tiny, embree) in cameras.items():
            a, b = tiny.render(x, y, yaw, rgb=True), embree.render(x, y, yaw, rgb=True)
            diff = np.abs(a.depth - b.depth)
            out[r]["depth"].append(float(np.mean(diff <= 0.03)))
            out[r]["median"].append(float(np.median(diff)))
            agree = np.abs(a.rgb.astype(int) - b.rgb).max(axis=2) <= 1
            out[r]["rgb"].append(float(np.mean(agree)))
            out[r]["rgb_off_floor"].append(float(np.mean(agree[~floor[embree.triangle_ids(x, y, yaw)]])))
    world.close()
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="procedural apartment seeds")
    parser.add_argument("--poses", type=int, default=40, help="random navigable poses per scene")
    parser.add_argument("--resolutions", type=int, nargs="+", default=[64, 128], help="square image sizes")
    parser.add_argument("--scene-files", nargs="*", default=[], help="imported scene files to compare on as well")
    parser.add_argument("--no-procedural", action="store_true", help="only the --scene-files")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    dense = dense_mesh_scene(args.seeds[0])
    dense_triangles = sum(len(m.faces) for m in dense.meshes)
    kinds = ("boxes", "meshes", f"seed {args.seeds[0]} as meshes, subdivided to {dense_triangles:,} triangles")
    rows = {(kind, r): {key: [] for key in STATS} for kind in kinds for r in args.resolutions}
    triangles = 0
    for file in args.scene_files:
        from skena_bench.scenes.types import Scene

        scene = Scene.load(file)
        kind = f"{scene.name} (imported, {sum(len(m.faces) for m in scene.meshes):,} triangles)"
        for r, stats in compare(scene, args.resolutions, args.poses, rng).items():
            rows[kind, r] = stats
    for seed in [] if args.no_procedural else args.seeds:
        boxes = generate_apartment(seed)
        meshes = mesh_scene(boxes)
        triangles += sum(len(m.faces) for m in meshes.meshes)
        scenes = [("boxes", boxes), ("meshes", meshes)] + ([(kinds[2], dense)] if seed == args.seeds[0] else [])
        for kind, scene in scenes:
            for r, stats in compare(scene, args.resolutions, args.poses, rng).items():
                for key, values in stats.items():
                    rows[kind, r][key] += values
    seeds = " ".join(map(str, args.seeds))
    if args.scene_files:
        print(f"embree vs tiny, {args.poses} random navigable poses in each of {', '.join(args.scene_files)}")
    if not args.no_procedural:
        print(f"embree vs tiny, {args.poses} random navigable poses in each of {len(args.seeds)} procedural apartments "
              f"(seeds {seeds}), as boxes and as meshes ({triangles:,} mesh triangles in all)")  # fmt: skip
    print()
    print("| scenes | resolution | poses | depth within 3 cm | worst pose | median \\|depth difference\\| | "
          "RGB within 1 level | worst pose | RGB within 1 level, floors left out |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    ok = True
    for (kind, r), s in rows.items():
        if not s["depth"]:
            continue
        depth, rgb = np.array(s["depth"]), np.array(s["rgb"])
        ok &= depth.mean() >= TARGET
        median = 1000 * np.median(s["median"])
        print(f"| {kind} | {r}x{r} | {len(depth)} | {100 * depth.mean():.2f} % | {100 * depth.min():.2f} % | "
              f"{median:.3f} mm | {100 * rgb.mean():.2f} % | {100 * rgb.min():.2f} % | "
              f"{100 * np.mean(s['rgb_off_floor']):.2f} % |")  # fmt: skip
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
