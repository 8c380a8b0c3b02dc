"""How closely the egl renderer's depth agrees with the TinyRenderer's, on random poses in procedural scenes.

Usage: python benchmarks/validate_egl_renderer.py [--scenes 5] [--poses 10] [--resolution 128]
On a machine without a GPU, PyBullet's EGL plugin runs on Mesa's llvmpipe, if installed.
"""

from __future__ import annotations

import argparse

import numpy as np

from skena_bench.config import TaskConfig
from skena_bench.scenes.procedural import generate_apartment
from skena_bench.sim.camera import EGLCamera, TinyCamera
from skena_bench.sim.world import World


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=5, help="procedural scenes (seeds 0..N-1)")
    parser.add_argument("--poses", type=int, default=10, help="random poses per scene")
    parser.add_argument("--resolution", type=int, default=128, help="square image size")
    args = parser.parse_args()
    task = TaskConfig().with_resolution(args.resolution)
    rng = np.random.default_rng(0)
    within, worst = [], 1.0
    for seed in range(args.scenes):
        scene = generate_apartment(seed)
        tiny_world, egl_world = World(scene, task), World(scene, task, prepare=EGLCamera.prepare_client)
        tiny, egl = TinyCamera(tiny_world, task.camera), EGLCamera(egl_world, task.camera)
        grid = scene.navigability(task.agent_radius, task.grid_cell, task.agent_height)
        free = np.argwhere(grid.navigable)
        for _ in range(args.poses):
            row, col = free[rng.integers(len(free))]
            x, y = (float(v) for v in grid.to_world(row, col))
            yaw = float(rng.uniform(-np.pi, np.pi))
            diff = np.abs(tiny.render(x, y, yaw).depth - egl.render(x, y, yaw).depth)
            within.append(float(np.mean(diff < 0.03)))
            worst = min(worst, within[-1])
        tiny_world.close()
        egl_world.close()
    print(f"egl vs tiny at {args.resolution}x{args.resolution}, {len(within)} poses in {args.scenes} scenes: "
          f"{100 * np.mean(within):.2f} % of pixels within 3 cm (worst pose {100 * worst:.2f} %)")  # fmt: skip


if __name__ == "__main__":
    main()
