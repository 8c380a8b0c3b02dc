"""Draw the README's figures from real runs: `python docs/make_figures.py [scenes] [episode] [sketches]` (writes
docs/*.png; all three with no argument)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as patches
import matplotlib.pyplot as plt
import numpy as np

from skena_bench.env import SkeNaEnv
from skena_bench.nav import ShortestPathExpert
from skena_bench.scenes import generate_apartment

OUT = Path(__file__).parent


def scenes_figure(seeds=(0, 3, 9, 10)) -> None:
    fig, axes = plt.subplots(1, len(seeds), figsize=(4.2 * len(seeds), 4))
    for ax, seed in zip(axes, seeds):
        scene = generate_apartment(seed)
        grid = scene.navigability()
        extent = (grid.x0, grid.x0 + grid.shape[1] * grid.cell, grid.y0, grid.y0 + grid.shape[0] * grid.cell)
        ax.imshow(grid.navigable, origin="lower", extent=extent, cmap="Greens", alpha=0.35, vmin=0, vmax=1.5)
        for b in scene.walls:
            ax.add_patch(patches.Rectangle((b.x0, b.y0), b.x1 - b.x0, b.y1 - b.y0, color="0.15"))
        for b in scene.obstacles:
            color = "tab:orange" if b.z1 < 0.88 else "tab:blue"
            ax.add_patch(patches.Rectangle((b.x0, b.y0), b.x1 - b.x0, b.y1 - b.y0, color=color, alpha=0.8))
        for room in scene.rooms:
            cx, cy = np.mean(room.polygon, axis=0)
            ax.text(cx, cy, room.type, ha="center", va="center", fontsize=7)
        ax.set_aspect("equal")
        ax.set_title(f"{scene.name}: {len(scene.rooms)} rooms, {scene.floor_area:.0f} m²", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(
        "procedural apartments (green: navigable for r = 0.18 m; orange: furniture under the camera, blue: above)"
    )
    fig.tight_layout()
    fig.savefig(OUT / "scenes.png", dpi=90)
    plt.close(fig)


def episode_figure(seed: int = 3) -> None:
    env = SkeNaEnv(split="val_unseen_high", resolution=128, rgb=True, render_mode="rgb_array")
    obs, _ = env.reset(options={"episode_index": seed})
    first = obs
    expert = ShortestPathExpert(env.scene.navigability(), env.task)
    frames = []
    while True:
        obs, _, terminated, truncated, info = env.step(expert.act(env.geodesic, *env.position, env.yaw))
        if len(frames) < 1 and info["distance_to_goal"] < 0.6 * env.episode.geodesic_distance:
            frames.append(obs)
        if terminated or truncated:
            break
    fig, axes = plt.subplots(1, 4, figsize=(16, 4.3))
    axes[0].imshow(first["sketch"])
    axes[0].set_title("sketch observation (high abstraction)", fontsize=9)
    axes[1].imshow(frames[0]["depth"][..., 0], cmap="viridis", vmin=0.5, vmax=5.0)
    axes[1].set_title("depth (m, clipped to 0.5-5.0), mid-episode", fontsize=9)
    axes[2].imshow(frames[0]["rgb"])
    axes[2].set_title("optional RGB, same pose", fontsize=9)
    axes[3].imshow(env.render())
    axes[3].set_title(f"expert path: SPL {info['spl']:.2f}, {info['steps']} steps, DTG {info['dtg']:.2f} m", fontsize=9)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"episode {env.episode.episode_id} (d0 = {env.episode.geodesic_distance:.1f} m)")
    fig.tight_layout()
    fig.savefig(OUT / "episode.png", dpi=90)
    plt.close(fig)
    env.close()


def sketches_figure(count: int = 6) -> None:
    """One episode in each of the first ``count`` unseen procedural scenes, drawn now by the sketch pipeline: low,
    high, and high with the discs only."""
    from skena_bench.dataset.sampling import UNSEEN_SCENE_SEEDS, sample_episode
    from skena_bench.scenes.procedural import cached_apartment
    from skena_bench.sketch.figure import styles_figure

    cases = []
    for i, seed in enumerate(UNSEEN_SCENE_SEEDS[:count]):
        scene = cached_apartment(seed)
        episode = sample_episode(scene, scene.navigability(), np.random.default_rng([0, i]), f"figure-{i}")
        cases.append((scene, episode))
    styles_figure(cases, OUT / "sketches.png")


FIGURES = {"scenes": scenes_figure, "episode": episode_figure, "sketches": sketches_figure}
"""Name -> the function drawing docs/<name>.png."""


if __name__ == "__main__":
    import sys

    for name in sys.argv[1:] or FIGURES:
        FIGURES[name]()
