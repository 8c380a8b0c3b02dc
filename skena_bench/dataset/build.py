"""Building SoR-procedural: scenes from seeds, episodes, both sketch styles, checksums.

Every episode is a pure function of (dataset seed, split group, index), so a build
is reproducible byte for byte and can be spread over worker processes.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import shutil
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from skena_bench.config import TASK_VERSION, TaskConfig
from skena_bench.dataset.episode import Episode
from skena_bench.dataset.sampling import SEEN_SCENE_SEEDS, UNSEEN_SCENE_SEEDS, EpisodeConstraints, sample_episode
from skena_bench.dataset.store import DATASET_NAME, DATASET_VERSION, MANIFEST, dataset_hash, sha256_file
from skena_bench.nav.expert import ShortestPathExpert
from skena_bench.nav.geodesic import GeodesicField
from skena_bench.scenes.procedural import GENERATOR_VERSION, cached_apartment
from skena_bench.scenes.types import Scene
from skena_bench.sim.world import World
from skena_bench.sketch.pipeline import PIPELINE_VERSION, SketchConfig, SketchQualityError, draw_sketch, stages
from skena_bench.sketch.styles import SketchStyle

GROUP_CODES = {"val_seen": 1, "val_unseen": 2, "train": 3}
"""Each episode list draws from its own random stream."""


@dataclass(frozen=True)
class DatasetConfig:
    """What a SoR-procedural build contains."""

    seed: int = 0
    """Root seed of every episode draw."""
    seen_scenes: tuple[int, ...] = SEEN_SCENE_SEEDS
    """Scene seeds for train and val_seen."""
    unseen_scenes: tuple[int, ...] = UNSEEN_SCENE_SEEDS
    """Scene seeds for val_unseen only."""
    val_episodes: int = 400
    """Episodes per val split (each drawn in both styles)."""
    train_episodes: int = 54_000
    """Size of the train split (generated on demand unless materialised)."""
    constraints: EpisodeConstraints = field(default_factory=EpisodeConstraints)
    sketch: SketchConfig = field(default_factory=SketchConfig)
    max_redraws: int = 20
    """Episodes redrawn per index when sampling, solving or sketching fails, before the build stops."""

    def __post_init__(self) -> None:
        if set(self.seen_scenes) & set(self.unseen_scenes):
            raise ValueError("a scene cannot be both seen and unseen")
        if not self.seen_scenes or not self.unseen_scenes:
            raise ValueError("a dataset needs at least one seen and one unseen scene")

    @classmethod
    def with_scene_count(cls, total: int, **kwargs: Any) -> DatasetConfig:
        """The default seeds cut down (or extended) to ``total`` scenes, split 60:11 as in the paper."""
        if total < 2:
            raise ValueError("--scenes needs at least 2 (one seen, one unseen)")
        unseen = max(1, round(total * 11 / 71))
        seen = total - unseen
        return cls(
            seen_scenes=tuple(range(seen)),
            unseen_scenes=tuple(UNSEEN_SCENE_SEEDS[0] + k for k in range(unseen)),
            **kwargs,
        )


def _scenes_for(config: DatasetConfig, group: str) -> tuple[int, ...]:
    return config.unseen_scenes if group == "val_unseen" else config.seen_scenes


def expert_solves(scene: Scene, episode: Episode, task: TaskConfig, world: World | None = None) -> bool:
    """Whether the shortest-path expert's plan reaches the goal from the start within the step limit.

    The plan's moves are checked in the PyBullet world, exactly as the env will check them.
    """
    grid = scene.navigability(task.agent_radius, task.grid_cell, task.agent_height)
    field_ = GeodesicField(grid, episode.goal_position)
    own = world is None
    world = world or World(scene, task, visuals=False)
    try:
        can_move = lambda x0, y0, x1, y1: not world.path_collides(x0, y0, x1, y1)  # noqa: E731
        plan = ShortestPathExpert(grid, task, can_move=can_move).plan(
            field_, *episode.start_position, episode.start_heading
        )
    finally:
        if own:
            world.close()
    return 0 < len(plan) < task.max_steps


def make_episode(
    config: DatasetConfig, group: str, index: int, with_sketches: bool, counts: Counter | None = None
) -> tuple[Episode, dict[str, Any]]:
    """Episode ``index`` of ``group`` and, for val groups, its sketches (images and data)."""
    seeds = _scenes_for(config, group)
    scene = cached_apartment(seeds[index % len(seeds)])
    task = TaskConfig()
    grid = scene.navigability(task.agent_radius, task.grid_cell, task.agent_height)
    counts = counts if counts is not None else Counter()
    for attempt in range(config.max_redraws):
        rng = np.random.default_rng([config.seed, GROUP_CODES[group], index, attempt])
        episode = sample_episode(scene, grid, rng, f"{group}-{index:05d}", config.constraints)
        episode = dataclasses.replace(episode, split=group)
        if not expert_solves(scene, episode, task):
            counts["dropped_not_expert_solvable"] += 1
            continue
        if not with_sketches:
            return episode, {}
        sketches = {}
        try:
            st = stages(scene, episode, config.sketch)
            for style in SketchStyle:
                sketch = draw_sketch(scene, episode, style, config.seed, config.sketch, st)
                counts[f"regenerated_{style.value}"] += sketch.attempts - 1
                sketches[style.value] = sketch
        except (SketchQualityError, ValueError):
            counts["dropped_sketch_failed_checks"] += 1
            continue
        return episode, sketches
    raise RuntimeError(f"{group} episode {index}: {config.max_redraws} draws all failed; the scene is unusable")


def _val_worker(args: tuple[DatasetConfig, str, int]) -> tuple[int, dict[str, Any], dict[str, Any], Counter]:
    config, group, index = args
    counts: Counter = Counter()
    episode, sketches = make_episode(config, group, index, with_sketches=True, counts=counts)
    return index, episode.to_dict(), {k: _sketch_payload(v) for k, v in sketches.items()}, counts


def _sketch_payload(sketch) -> dict[str, Any]:
    ok, png = cv2.imencode(".png", cv2.cvtColor(sketch.image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    assert ok
    return {
        "png": png.tobytes(),
        "sketch_start": [round(float(v), 6) for v in sketch.start],
        "sketch_goal": [round(float(v), 6) for v in sketch.goal],
        "sketch_heading": round(float(sketch.heading), 6),
        "strokes": sketch.strokes,
        "attempts": sketch.attempts,
        "room_ids": list(sketch.room_ids),
    }


def _ordered(tasks: list, worker, workers: int, desc: str, progress: bool) -> Iterator:
    bar = tqdm(total=len(tasks), desc=desc, unit="ep", disable=not progress)
    if workers <= 1:
        for t in tasks:
            yield worker(t)
            bar.update()
    else:
        with mp.get_context("spawn").Pool(workers) as pool:
            for result in pool.imap(worker, tasks, chunksize=4):
                yield result
                bar.update()
    bar.close()


def train_episodes(config: DatasetConfig, count: int, start: int = 0) -> Iterator[Episode]:
    """Train episodes ``start .. start+count-1`` (generated on demand, always the same for an index)."""
    for index in range(start, start + count):
        yield make_episode(config, "train", index, with_sketches=False)[0]


def build_dataset(
    out: str | Path,
    config: DatasetConfig | None = None,
    materialise_train: int = 0,
    workers: int = 1,
    progress: bool = True,
    overwrite: bool = False,
) -> Path:
    """Build the dataset into ``out``: manifest, episode lists, sketch PNGs; returns the manifest path."""
    cfg = config or DatasetConfig()
    out = Path(out)
    if (out / MANIFEST).exists() and not overwrite:
        raise FileExistsError(f"{out} already holds a dataset; pass overwrite=True (--overwrite) to replace it")
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "episodes").mkdir(parents=True)
    counts: Counter = Counter()
    files: dict[str, str] = {}
    episode_files: dict[str, str] = {}
    splits: dict[str, Any] = {}
    for group in ("val_seen", "val_unseen"):
        tasks = [(cfg, group, i) for i in range(cfg.val_episodes)]
        records = []
        for style in SketchStyle:
            (tmp / "sketches" / f"{group}_{style.value}").mkdir(parents=True)
        for index, ep, sketches, c in _ordered(tasks, _val_worker, workers, group, progress):
            counts.update(c)
            ep["info"]["sketches"] = {}
            for style, payload in sketches.items():
                rel = f"sketches/{group}_{style}/{index:05d}.png"
                (tmp / rel).write_bytes(payload.pop("png"))
                files[rel] = sha256_file(tmp / rel)
                ep["info"]["sketches"][style] = {"sketch_file": rel, **payload}
            records.append(ep)
        rel = f"episodes/{group}.json"
        (tmp / rel).write_text(json.dumps(records, indent=1, sort_keys=True) + "\n")
        files[rel] = sha256_file(tmp / rel)
        episode_files[group] = rel
        for style in SketchStyle:
            splits[f"{group}_{style.value}"] = {
                "episodes": len(records),
                "style": style.value,
                "scenes": len(_scenes_for(cfg, group)),
            }
    train_entry: dict[str, Any] = {"episodes": cfg.train_episodes, "style": "mixed", "scenes": len(cfg.seen_scenes)}
    if materialise_train:
        eps = [e.to_dict() for e in tqdm(train_episodes(cfg, materialise_train), total=materialise_train,
                                         desc="train", unit="ep", disable=not progress)]  # fmt: skip
        rel = "episodes/train.json"
        (tmp / rel).write_text(json.dumps(eps, indent=1, sort_keys=True) + "\n")
        files[rel] = sha256_file(tmp / rel)
        episode_files["train"] = rel
        train_entry["episodes"] = materialise_train
    train_entry["materialised"] = bool(materialise_train)
    splits = {"train": train_entry, **splits}
    scenes = {}
    for group, seeds in (("seen", cfg.seen_scenes), ("unseen", cfg.unseen_scenes)):
        for seed in seeds:
            scene = cached_apartment(seed)
            scenes[scene.name] = {
                "seed": seed,
                "group": group,
                "content_hash": scene.content_hash(),
                "rooms": len(scene.rooms),
                "floor_area": round(scene.floor_area, 2),
            }
    manifest = {
        "name": DATASET_NAME,
        "version": DATASET_VERSION,
        "task_version": TASK_VERSION,
        "scene_generator_version": GENERATOR_VERSION,
        "sketch_pipeline_version": PIPELINE_VERSION,
        "config": json.loads(json.dumps(dataclasses.asdict(cfg))),
        "splits": splits,
        "episode_files": episode_files,
        "scenes": scenes,
        "quality": dict(sorted(counts.items())),
        "files": dict(sorted(files.items())),
    }
    manifest["dataset_hash"] = dataset_hash(manifest)
    (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return out / MANIFEST
