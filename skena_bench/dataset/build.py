"""Building SoR-procedural: scenes from seeds, episodes, both sketch styles, checksums.

Every episode is a pure function of (dataset seed, split group, index), so a build
is reproducible byte for byte and can be spread over worker processes, or over a Ray
cluster (``backend="ray"``: every val episode and every scene a Ray task), with the
same files and checksums.
"""

from __future__ import annotations

import functools
import json
import multiprocessing as mp
import os
import shutil
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import cv2
from tqdm import tqdm

from skena_bench.cluster import ordered_map, ray_session
from skena_bench.config import TASK_VERSION
from skena_bench.core import Episode, SketchStyle, sha256_file
from skena_bench.dataset.generate import DatasetConfig, episode_draws, generate_episode
from skena_bench.dataset.manifest import (
    DATASET_NAME,
    DATASET_VERSION,
    MANIFEST,
    Manifest,
    SceneEntry,
    SplitEntry,
    dataset_hash,
)
from skena_bench.errors import InvalidArgument
from skena_bench.scenes.procedural import GENERATOR_VERSION, cached_apartment
from skena_bench.scenes.types import Scene
from skena_bench.sketch.pipeline import PIPELINE_VERSION, Sketch, SketchQualityError, draw_sketch, stages

SCENES = "scenes"
"""Folder of a dataset built on imported scenes that holds their scene files."""
IMPORTED_DATASET_NAME = "sor-imported"
"""The name of a dataset built on imported scenes (``skena-bench dataset build --scene-dir``)."""


def imported_scene_files(scene_dir: str | Path) -> list[Path]:
    """The scene files of a folder written by ``skena-bench scenes import``, in build order (sorted by name): scene
    number k of an imported build (its "seed") is the k-th."""
    files = sorted(Path(scene_dir).glob("*.json.gz"))
    if not files:
        raise InvalidArgument(f"--scene-dir {scene_dir} holds no scene files (*.json.gz); make them with "
                              "`skena-bench scenes import MESH... --out DIR`")  # fmt: skip
    return files


@functools.lru_cache(maxsize=8)
def _imported_scene(scene_dir: str, number: int) -> Scene:
    return Scene.load(imported_scene_files(scene_dir)[number])


def scene_source(scene_dir: str | None) -> Callable[[int], Scene]:
    """Scene number (seed) -> scene: the procedural generator, or the imported scenes of ``scene_dir``."""
    return cached_apartment if scene_dir is None else functools.partial(_imported_scene, str(scene_dir))


def make_episode(
    config: DatasetConfig,
    group: str,
    index: int,
    counts: Counter | None = None,
    scene_of: Callable[[int], Scene] = cached_apartment,
) -> tuple[Episode, dict[str, Sketch]]:
    """Val episode ``index`` of ``group`` and its sketch in each style, redrawn while a sketch fails the checks."""
    scene = scene_of(config.scene_seed(group, index))
    counts = counts if counts is not None else Counter()
    for episode in episode_draws(config, group, index, counts, scene_of=scene_of):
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
    raise AssertionError("episode_draws raises when its draws run out")


def _val_worker(
    args: tuple[DatasetConfig, str, int, str | None],
) -> tuple[int, dict[str, Any], dict[str, Any], Counter]:
    config, group, index, scene_dir = args
    counts: Counter = Counter()
    episode, sketches = make_episode(config, group, index, counts, scene_source(scene_dir))
    return index, episode.to_dict(), {k: _sketch_payload(v) for k, v in sketches.items()}, counts


def _train_worker(args: tuple[DatasetConfig, str, int, str | None]) -> dict[str, Any]:
    config, group, index, scene_dir = args
    return generate_episode(config, group, index, scene_of=scene_source(scene_dir)).to_dict()


def _sketch_payload(sketch: Sketch) -> dict[str, Any]:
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


def _scene_worker(args: tuple[int, str, str | None]) -> tuple[str, SceneEntry]:
    seed, group, scene_dir = args
    scene = scene_source(scene_dir)(seed)
    entry = SceneEntry(
        seed=seed,
        group=group,
        content_hash=scene.content_hash(),
        rooms=len(scene.rooms),
        floor_area=round(scene.floor_area, 2),
        file=None if scene_dir is None else f"{SCENES}/{imported_scene_files(scene_dir)[seed].name}",
    )
    return scene.name, entry


def _ordered(tasks: list, worker, workers: int, desc: str, progress: bool, ray: ModuleType | None = None) -> Iterator:
    """``worker(t)`` for each task, in order: here (one worker), in a pool of processes, or as Ray tasks."""
    bar = tqdm(total=len(tasks), desc=desc, unit="ep", disable=not progress)
    if ray is not None:
        for result in ordered_map(ray, worker, tasks, in_flight=workers):
            yield result
            bar.update()
    elif workers <= 1:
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
        yield generate_episode(config, "train", index)


def build_dataset(
    out: str | Path,
    config: DatasetConfig | None = None,
    materialise_train: int = 0,
    workers: int | None = 1,
    progress: bool = True,
    overwrite: bool = False,
    backend: str = "local",
    address: str | None = None,
    scene_dir: str | Path | None = None,
) -> Path:
    """Build the dataset into ``out``: manifest, episode lists, sketch PNGs; returns the manifest path.

    ``scene_dir``: build on the imported scenes of that folder (``skena-bench scenes import``) instead of
    procedural ones; ``config``'s scene numbers then index its scene files sorted by name
    (``DatasetConfig.imported``), and the scene files are stored in the dataset (``scenes/``, checksummed). The
    workers read the stored copies from the output folder, so with ``backend="ray"`` on several machines that
    folder must be on a filesystem every node sees.

    ``backend`` ``local``: ``workers`` processes on this machine (None: 1). ``ray``: every val episode and scene a
    Ray task, ``workers`` of them submitted at a time (None: twice the cluster's CPUs), on the cluster at
    ``address`` (see ``skena_bench.cluster.ray_session``; None: a Ray local to this build). The same files either way.
    """
    if backend not in ("local", "ray"):
        raise InvalidArgument(f"unknown backend {backend!r}; choose local or ray")
    if address is not None and backend != "ray":
        raise InvalidArgument(f"--address {address}: a Ray cluster's address is for --backend ray")
    out = Path(out)
    if (out / MANIFEST).exists() and not overwrite:
        raise FileExistsError(f"{out} already holds a dataset; pass overwrite=True (--overwrite) to replace it")
    cfg = config or DatasetConfig()
    if scene_dir is not None:
        count = len(imported_scene_files(scene_dir))
        needed = max(max(cfg.seen_scenes), max(cfg.unseen_scenes)) + 1
        if needed > count:
            raise InvalidArgument(f"--scene-dir {scene_dir} holds {count} scene(s); the config numbers {needed}")
    if backend == "local":
        return _build(out, cfg, materialise_train, workers or 1, progress, None, scene_dir)
    with ray_session(address, workers or os.cpu_count() or 1, "dataset build --backend ray") as ray:
        in_flight = workers or 2 * max(1, int(ray.cluster_resources().get("CPU", 1)))
        return _build(out, cfg, materialise_train, in_flight, progress, ray, scene_dir)


def _build(
    out: Path,
    cfg: DatasetConfig,
    materialise_train: int,
    workers: int,
    progress: bool,
    ray: ModuleType | None,
    scene_dir: str | Path | None = None,
) -> Path:
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "episodes").mkdir(parents=True)
    counts: Counter = Counter()
    files: dict[str, str] = {}
    stored_scenes: str | None = None
    if scene_dir is not None:  # the scenes travel with the dataset; the workers read the stored copies
        (tmp / SCENES).mkdir()
        for path in imported_scene_files(scene_dir):
            shutil.copyfile(path, tmp / SCENES / path.name)
            files[f"{SCENES}/{path.name}"] = sha256_file(tmp / SCENES / path.name)
        stored_scenes = str(tmp / SCENES)
    episode_files: dict[str, str] = {}
    splits: dict[str, SplitEntry] = {}
    for group in ("val_seen", "val_unseen"):
        tasks = [(cfg, group, i, stored_scenes) for i in range(cfg.val_episodes)]
        records = []
        for style in SketchStyle:
            (tmp / "sketches" / f"{group}_{style.value}").mkdir(parents=True)
        for index, ep, sketches, c in _ordered(tasks, _val_worker, workers, group, progress, ray):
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
            splits[f"{group}_{style.value}"] = SplitEntry(
                episodes=len(records), style=style.value, scenes=len(cfg.scene_seeds(group))
            )
    if materialise_train:
        tasks = [(cfg, "train", i, stored_scenes) for i in range(materialise_train)]
        eps = list(_ordered(tasks, _train_worker, workers, "train", progress, ray))
        rel = "episodes/train.json"
        (tmp / rel).write_text(json.dumps(eps, indent=1, sort_keys=True) + "\n")
        files[rel] = sha256_file(tmp / rel)
        episode_files["train"] = rel
    train = SplitEntry(
        episodes=materialise_train or cfg.train_episodes,
        style="mixed",
        scenes=len(cfg.seen_scenes),
        materialised=bool(materialise_train),
    )
    splits = {"train": train, **splits}
    scene_tasks = [(seed, group, stored_scenes) for group, seeds in (("seen", cfg.seen_scenes),
                   ("unseen", cfg.unseen_scenes)) for seed in seeds]  # fmt: skip
    # here one by one for a local build (cheap, and the episodes' workers have gone), as tasks on Ray
    scenes = dict(_ordered(scene_tasks, _scene_worker, workers if ray else 1, "scenes", False, ray))
    manifest = Manifest(
        name=DATASET_NAME if scene_dir is None else IMPORTED_DATASET_NAME,
        version=DATASET_VERSION,
        task_version=TASK_VERSION,
        scene_generator_version=GENERATOR_VERSION,
        sketch_pipeline_version=PIPELINE_VERSION,
        config=cfg,
        splits=splits,
        episode_files=episode_files,
        scenes=scenes,
        quality=dict(sorted(counts.items())),
        files=files,
        dataset_hash=dataset_hash(files, scenes),
    )
    (tmp / MANIFEST).write_bytes(manifest.to_bytes())
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return out / MANIFEST
