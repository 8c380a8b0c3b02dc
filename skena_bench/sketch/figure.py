"""Figures of the sketch pipeline: one episode's stages side by side; several episodes in every style."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from skena_bench.core import Episode, SketchStyle
from skena_bench.plotting import pyplot, save_figure
from skena_bench.scenes.types import Scene
from skena_bench.sketch.pipeline import PIPELINE_VERSION, SketchConfig, draw_sketch, stages


def pipeline_figure(scene: Scene, episode: Episode, out: str | Path, seed: int = 0, config: SketchConfig | None = None):
    """Write a PNG with the pipeline stages of ``episode`` side by side; returns the path."""
    plt = pyplot()
    cfg = config or SketchConfig()
    st = stages(scene, episode, cfg)
    low = draw_sketch(scene, episode, SketchStyle.LOW, seed, cfg, st)
    high = draw_sketch(scene, episode, SketchStyle.HIGH, seed, cfg, st)
    occ, layout = st.occupancy, st.layout
    extent = (occ.x0, occ.x0 + occ.free.shape[1] * occ.cell, occ.y0, occ.y0 + occ.free.shape[0] * occ.cell)
    fig, axes = plt.subplots(1, 5, figsize=(20, 4.4))
    axes[0].imshow(occ.free, origin="lower", extent=extent, cmap="gray", interpolation="nearest")
    axes[0].set_title("1. occupancy at agent height")
    axes[1].imshow(layout.free, origin="lower", extent=extent, cmap="gray", interpolation="nearest")
    axes[1].set_title("2. denoised layout")
    shade = np.where(st.region.free, 1.0, np.where(layout.free, 0.55, 0.0))
    axes[2].imshow(shade, origin="lower", extent=extent, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    axes[2].plot(st.route[:, 0], st.route[:, 1], color="tab:orange", lw=2, label="A* route")
    axes[2].plot(*episode.start_position, "o", color="#285ae6", ms=8)
    axes[2].plot(*episode.goal_position, "o", color="#9628be", ms=8)
    xmin, ymin, xmax, ymax = st.region.bounds
    axes[2].plot([xmin, xmax, xmax, xmin, xmin], [ymin, ymin, ymax, ymax, ymin], "--", color="tab:red", lw=1)
    axes[2].set_title(f"3. rooms on the route {list(st.region.room_ids)}, crop")
    axes[3].imshow(low.image)
    axes[3].set_title(f"4. low abstraction ({low.strokes} polygon vertices)")
    axes[4].imshow(high.image)
    axes[4].set_title(f"5. high abstraction ({high.strokes} strokes)")
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    return save_figure(fig, out, f"{episode.episode_id} in {scene.name}: d0 = {episode.geodesic_distance:.1f} m")


def styles_figure(
    cases: list[tuple[Scene, Episode]], out: str | Path, seed: int = 0, config: SketchConfig | None = None
) -> Path:
    """Write a PNG with each episode (a column) drawn low, high, and high with the discs only (task v2's markers);
    returns the path."""
    plt = pyplot()
    cfg = config or SketchConfig()
    discs = replace(cfg, markers=replace(cfg.markers, heading_arrow=False))
    rows = (
        ("low", SketchStyle.LOW, cfg),
        ("high", SketchStyle.HIGH, cfg),
        ("high, discs only", SketchStyle.HIGH, discs),
    )
    fig, axes = plt.subplots(len(rows), len(cases), figsize=(3 * len(cases), 3.2 * len(rows)), squeeze=False)
    for col, (scene, episode) in enumerate(cases):
        st = stages(scene, episode, cfg)
        for row, (name, style, row_cfg) in enumerate(rows):
            sketch = draw_sketch(scene, episode, style, seed, row_cfg, st)
            ax = axes[row][col]
            ax.imshow(sketch.image)
            ax.set_title(f"{name}: {episode.episode_id}\n{sketch.strokes} {'vertices' if name == 'low' else 'strokes'}",
                         fontsize=8)  # fmt: skip
            ax.set_xticks([])
            ax.set_yticks([])
    return save_figure(fig, out, f"the same episodes in both styles (sketch pipeline v{PIPELINE_VERSION})")
