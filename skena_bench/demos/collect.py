"""The collector: the shortest-path expert plays split episodes, shard by shard, in this process or in workers.

Shards are dealt whole to spawned worker processes (a pool: the next free worker takes the next
shard; the shards do not depend on who plays them). Each worker writes its shards itself; this
process is the only writer of the index, updated atomically after every finished shard.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import multiprocessing as mp
import os
import shutil
import signal
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

import skena_bench
from skena_bench.config import TaskConfig
from skena_bench.core import sha256_file
from skena_bench.dataset.store import Dataset
from skena_bench.demos.config import DemoConfig
from skena_bench.demos.store import (
    DEPTH_SCALE,
    FORMAT,
    FORMAT_VERSION,
    INDEX,
    META,
    check_shard,
    has_rgb,
    meta_bytes,
    read_index,
    shard_arrays,
    shard_name,
)
from skena_bench.env import SkeNaEnv
from skena_bench.errors import RunError, RunInterrupted, UserError
from skena_bench.eval.runner import write_json_atomic
from skena_bench.eval.sidecar import output_lock
from skena_bench.nav.expert import ShortestPathExpert

# -- one episode ---------------------------------------------------------------


def play_expert_episode(env: SkeNaEnv, index: int, seed: int) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """(per-step arrays, episode record) of split episode ``index`` played by the shortest-path expert.

    The expert sees the true pose and plans in the PyBullet world's own free space, as the oracle
    baseline does. Each step stores the observation the action was taken in and the env's labels of
    that state (and, from an env built with ``rgb=True``, its RGB image channels first as ``rgb``);
    the episode ends with the expert's STOP (or the step limit). A train episode whose
    sketch fails the checks is replaced by the env with another one (``replaced`` in the record).
    """
    replacements = env.train_sketch_replacements
    obs, info = env.reset(seed=seed, options={"episode_index": index})
    episode = env.episode
    assert episode is not None
    task, world = env.task, env.world
    grid = env.scene.navigability(task.agent_radius, task.grid_cell, task.agent_height)
    expert = ShortestPathExpert(grid, task, can_move=lambda x0, y0, x1, y1: not world.path_collides(x0, y0, x1, y1))
    goal = np.asarray(info["goal"], dtype=np.float32)
    depth, rgb, pose, actions, distance = [], [], [], [], []
    while True:
        x, y = env.position
        action = expert.act(env.geodesic, x, y, env.yaw)
        depth.append(obs["depth"][..., 0])
        if env.task.rgb:
            rgb.append(obs["rgb"].transpose(2, 0, 1))
        pose.append(obs["pose"])
        actions.append(action)
        distance.append(info["distance_to_goal"])
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    n = len(actions)
    taken = np.asarray(actions, dtype=np.uint8)
    steps = {
        "depth": np.rint(np.clip(np.stack(depth), 0.0, 65.535) * DEPTH_SCALE).astype(np.uint16),
        "pose": np.stack(pose).astype(np.float32),
        "action": taken,
        "expert_action": taken.copy(),  # the expert acts here; a DAgger collector's would differ
        "goal": np.repeat(goal[None], n, axis=0),
        "distance": np.asarray(distance, dtype=np.float32),
        "step": np.arange(n, dtype=np.int16),
    }
    if env.task.rgb:
        steps["rgb"] = np.stack(rgb).astype(np.uint8)
    result = env.measure.result()
    record = {
        "index": index,
        "episode_id": episode.episode_id,
        "replaced": env.train_sketch_replacements > replacements,
        "scene_id": episode.scene_id,
        "d0": float(episode.geodesic_distance),
        "steps": n,
        "success": bool(result["success"]),
        "spl": float(result["spl"]),
        "path_length": float(result["path_length"]),
    }
    sketch = env.sketch_observation
    sketch.setdefault("sketch_heading", np.full(1, np.nan, dtype=np.float32))  # task v2 gives no heading
    sketch["sketch"] = np.ascontiguousarray(sketch["sketch"].transpose(2, 0, 1))  # stored as a network takes it
    return {**steps, **sketch}, record


# -- one shard -----------------------------------------------------------------


@dataclass(frozen=True)
class ShardJob:
    """One shard to collect: split episodes [start, stop)."""

    config: DemoConfig
    settings: dict[str, Any]
    """The collection's settings, as its index holds them."""
    number: int
    start: int
    stop: int

    @property
    def name(self) -> str:
        return shard_name(self.number)


_PROCESS: dict[str, Any] = {"report": None, "parent": None, "env": None, "env_key": None}
"""State of a collecting process: where each finished episode's transitions are reported, the collector's
pid (in a worker), the env."""


def _init_worker(counts: Any, parent: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the collector, which then stops the workers

    def report(transitions: int) -> None:
        with counts.get_lock():
            counts[0] += transitions
            counts[1] += 1

    _PROCESS.update(report=report, parent=parent)


def _close_env() -> None:
    if _PROCESS["env"] is not None:
        _PROCESS["env"].close()
    _PROCESS.update(env=None, env_key=None)


def _env_for(config: DemoConfig) -> SkeNaEnv:
    """This process's env for ``config``, built once and kept for the next shards."""
    spec = config.env_spec()
    if _PROCESS["env_key"] != spec:
        _close_env()
        _PROCESS["env"] = SkeNaEnv(env_spec=spec)
        _PROCESS["env_key"] = spec
    return _PROCESS["env"]


def collect_shard(job: ShardJob) -> dict[str, Any]:
    """Play the shard's episodes and write the shard atomically; its index entry.

    An error propagates as a RuntimeError naming the episode or the shard (and the traceback, which a
    worker process cannot pass on otherwise).
    """
    env = _env_for(job.config)
    report, parent = _PROCESS["report"], _PROCESS["parent"]
    episodes: list[tuple[dict[str, np.ndarray], dict[str, Any]]] = []
    for index in range(job.start, job.stop):
        if parent is not None and os.getppid() != parent:
            os._exit(0)  # the collector died: no orphan goes on working
        try:
            episodes.append(play_expert_episode(env, index, job.config.seed + index))
        except Exception as exc:
            raise RuntimeError(
                f"episode {index} of {job.name} failed: {type(exc).__name__}: {exc}\n{traceback.format_exc()}"
            ) from None
        if report is not None:
            report(episodes[-1][1]["steps"])
    try:
        return write_shard(Path(job.config.out), job, episodes)
    except OSError as exc:
        raise RuntimeError(f"writing {job.name} into {job.config.out} failed: {exc}") from None


def _shard_arrays(job: ShardJob, episodes: list[tuple[dict[str, np.ndarray], dict[str, Any]]]):
    """Every array of the shard (``shard_arrays``), the episodes' rows one after another (empty arrays of the right
    shape if none)."""
    r, s = job.config.resolution, job.config.sketch_size
    keys = shard_arrays(job.settings)
    shapes = {
        "depth": ((r, r), np.uint16),
        "rgb": ((3, r, r), np.uint8),
        "pose": ((3,), np.float32),
        "action": ((), np.uint8),
        "expert_action": ((), np.uint8),
        "goal": ((2,), np.float32),
        "distance": ((), np.float32),
        "step": ((), np.int16),
        "sketch": ((3, s, s), np.uint8),
        "sketch_start": ((2,), np.float32),
        "sketch_goal": ((2,), np.float32),
        "sketch_heading": ((1,), np.float32),
    }
    per_episode = ("sketch", "sketch_start", "sketch_goal", "sketch_heading")
    arrays = {}
    for key, (shape, dtype) in shapes.items():
        if key not in keys:
            continue
        parts = [e[key][None] if key in per_episode else e[key] for e, _ in episodes]
        arrays[key] = np.concatenate(parts).astype(dtype) if parts else np.zeros((0, *shape), dtype)
    lengths = np.array([record["steps"] for _, record in episodes], dtype=np.int64)
    arrays["episode"] = np.repeat(np.arange(len(episodes), dtype=np.int32), lengths)
    arrays["episode_index"] = np.array([record["index"] for _, record in episodes], dtype=np.int64)
    arrays["offsets"] = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    return {key: arrays[key] for key in keys}


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_synced(path: Path, write: Callable[[Any], Any]) -> None:
    with open(path, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())


def write_shard(root: Path, job: ShardJob, episodes: list[tuple[dict[str, np.ndarray], dict[str, Any]]]) -> dict:
    """Write the shard into a temporary folder, fsync it and rename it into place; its index entry."""
    arrays = _shard_arrays(job, episodes)
    tmp = root / f".{job.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    described = {}
    for key, array in arrays.items():
        path = tmp / f"{key}.npy"
        _write_synced(path, lambda f, a=array: np.lib.format.write_array(f, a, allow_pickle=False))
        described[key] = {"sha256": sha256_file(path), "dtype": array.dtype.str, "shape": list(array.shape)}
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "name": job.name,
        "settings": job.settings,
        "episode_range": [job.start, job.stop],
        "transitions": int(arrays["offsets"][-1]),
        "arrays": described,
        "episodes": [record for _, record in episodes],
    }
    data = meta_bytes(meta)
    _write_synced(tmp / META, lambda f: f.write(data))
    _fsync_dir(tmp)
    final = root / job.name
    os.rename(tmp, final)
    _fsync_dir(root)
    return _index_entry(meta, hashlib.sha256(data).hexdigest(), final)


def _index_entry(meta: dict[str, Any], meta_sha256: str, folder: Path) -> dict[str, Any]:
    return {
        "name": meta["name"],
        "episode_range": meta["episode_range"],
        "episodes": len(meta["episodes"]),
        "replaced": sum(r["replaced"] for r in meta["episodes"]),
        "transitions": meta["transitions"],
        "bytes": sum(f.stat().st_size for f in folder.iterdir()),
        "sha256": meta_sha256,
    }


# -- a collection --------------------------------------------------------------


@dataclass
class Collection:
    """What ``collect_demos`` did."""

    index: dict[str, Any]
    """The collection's index, as written to ``path``."""
    path: Path
    """The index file."""
    transitions_collected: int
    """Transitions collected by this call (fewer than the total when it resumed a collection)."""
    seconds: float
    """Wall time of this call."""


def plan(settings: dict[str, Any]) -> list[tuple[int, int, int]]:
    """(shard number, first episode, end) of every shard of a collection with ``settings``."""
    n, k = settings["episodes"], settings["shard_episodes"]
    return [(i, i * k, min(n, (i + 1) * k)) for i in range(math.ceil(n / k))]


def _settings_mismatch(found: dict[str, Any], expected: dict[str, Any]) -> str:
    def value(settings: dict[str, Any], key: str) -> Any:
        return has_rgb(settings) if key == "rgb" else settings.get(key)  # settings without rgb: no RGB

    return "; ".join(
        f"{key}: {value(found, key)!r} then, {value(expected, key)!r} now"
        for key in sorted(set(found) | set(expected))
        if value(found, key) != value(expected, key)
    )


def _new_index(settings: dict[str, Any], dataset: Dataset, config: DemoConfig) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "skena_bench_version": skena_bench.__version__,
        "settings": settings,
        "dataset": {"version": dataset.version, "hash": dataset.hash},
        "task": dataclasses.replace(TaskConfig().with_resolution(config.resolution), rgb=config.rgb).to_dict(),
        "arrays": shard_arrays(settings),
        "shards": [],
        "totals": {},
        "complete": False,
    }


def _set_totals(index: dict[str, Any]) -> None:
    shards = index["shards"] = sorted(index["shards"], key=lambda s: s["episode_range"][0])
    planned = len(plan(index["settings"]))
    index["totals"] = {
        "shards": len(shards),
        "shards_planned": planned,
        "episodes": sum(s["episodes"] for s in shards),
        "replaced_episodes": sum(s["replaced"] for s in shards),
        "transitions": sum(s["transitions"] for s in shards),
        "bytes": sum(s["bytes"] for s in shards),
    }
    index["complete"] = len(shards) == planned


def _prepare(root: Path, config: DemoConfig, settings: dict[str, Any], dataset: Dataset) -> dict[str, Any]:
    """The index to continue: a new one, or the checked one of the collection being resumed."""
    for stale in root.glob(".shard-*.tmp-*"):  # shards a killed run was writing (we hold the lock)
        shutil.rmtree(stale, ignore_errors=True)
    folders = sorted(p for p in root.glob("shard-*") if p.is_dir())
    if config.overwrite:
        for folder in folders:
            shutil.rmtree(folder)
        (root / INDEX).unlink(missing_ok=True)
        folders = []
    if (root / INDEX).exists():
        if not config.resume:
            raise RunError(f"{root} already holds a collection ({INDEX}); pass --resume to continue it "
                           "or --overwrite to replace it")  # fmt: skip
        index = read_index(root)
        if index["settings"] != settings:
            raise RunError(
                f"{root / INDEX} belongs to another collection ({_settings_mismatch(index['settings'], settings)}); "
                "resume it with the same settings and data, or pass --overwrite to start afresh"
            )
    elif folders and not config.resume:
        raise RunError(f"{root} holds shard folders but no {INDEX}; pass --resume to keep those that match these "
                       "settings, or --overwrite to replace them")  # fmt: skip
    else:
        index = _new_index(settings, dataset, config)
    listed = {s["name"]: s for s in index["shards"]}
    for entry in listed.values():
        check_shard(root / entry["name"], entry["sha256"])
    planned = {shard_name(number): [start, stop] for number, start, stop in plan(settings)}
    for folder in folders:  # finished and renamed, but the run died before the index said so
        if folder.name in listed:
            continue
        meta = check_shard(folder)
        if meta.get("settings") != settings or planned.get(folder.name) != meta.get("episode_range"):
            raise RunError(f"{folder} was collected with other settings; delete it, or pass --overwrite")
        listed[folder.name] = _index_entry(meta, hashlib.sha256((folder / META).read_bytes()).hexdigest(), folder)
    index["shards"] = list(listed.values())
    _set_totals(index)
    return index


def collect_demos(config: DemoConfig, progress: bool = True) -> Collection:
    """Collect the expert's demonstrations into ``config.out``; what was done. RunError when it cannot go on."""
    t0 = time.perf_counter()
    config.check()
    dataset = Dataset(config.data)
    total = len(dataset.split(config.split))
    n = total if config.episodes is None else config.episodes
    if not 1 <= n <= total:
        raise RunError(f"--episodes {config.episodes} is outside 1..{total} for {config.split}")
    settings = config.settings(n, dataset.hash)
    root = Path(config.out)
    if root.exists() and not root.is_dir():
        raise RunError(f"--out {root} is a file; give a directory for the collection")
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunError(f"cannot create {root}: {exc.strerror}; choose another --out") from None
    with output_lock(root / INDEX):
        index = _prepare(root, config, settings, dataset)
        write_json_atomic(index, root / INDEX)
        done = {s["name"] for s in index["shards"]}
        jobs = [ShardJob(config, settings, *shard) for shard in plan(settings) if shard_name(shard[0]) not in done]
        before = index["totals"]["transitions"]
        _run_jobs(config, jobs, index, root, progress)
    return Collection(index, root / INDEX, index["totals"]["transitions"] - before, time.perf_counter() - t0)


def _run_jobs(config: DemoConfig, jobs: list[ShardJob], index: dict[str, Any], root: Path, progress: bool) -> None:
    """Collect ``jobs`` (here, or in spawned workers), adding each finished shard to the index on disk."""
    totals = index["totals"]
    start_transitions, start_episodes = totals["transitions"], totals["episodes"]
    n = index["settings"]["episodes"]
    bar = tqdm(initial=start_transitions, unit="tr", unit_scale=True, desc=f"demos {config.split}",
               disable=not progress or not jobs)  # fmt: skip

    def show(transitions: int, episodes: int) -> None:
        bar.update(start_transitions + transitions - bar.n)
        bar.set_postfix(episodes=f"{start_episodes + episodes}/{n}")

    def finished(entry: dict[str, Any]) -> None:
        index["shards"].append(entry)
        _set_totals(index)
        write_json_atomic(index, root / INDEX)

    try:
        if config.workers == 1 or len(jobs) <= 1:
            _run_here(jobs, finished, show)
        else:
            _run_in_workers(config.workers, jobs, finished, show)
    except KeyboardInterrupt:
        raise RunInterrupted(
            f"interrupted; {len(index['shards'])} finished shards are kept in {root}; rerun with --resume to go on"
        ) from None
    except RuntimeError as exc:
        if isinstance(exc, UserError):
            raise
        raise RunError(
            f"{exc}\n{len(index['shards'])} finished shards are kept in {root}; fix the cause and rerun with --resume"
        ) from None
    finally:
        bar.close()


def _run_here(jobs: list[ShardJob], finished: Callable, show: Callable) -> None:
    counts = [0, 0]  # transitions, episodes

    def report(transitions: int) -> None:
        counts[0] += transitions
        counts[1] += 1
        show(*counts)

    _PROCESS.update(report=report, parent=None)
    try:
        for job in jobs:
            finished(collect_shard(job))
            show(*counts)
    finally:
        _PROCESS["report"] = None
        _close_env()


def _run_in_workers(workers: int, jobs: list[ShardJob], finished: Callable, show: Callable) -> None:
    ctx = mp.get_context("spawn")
    counts = ctx.Array("q", 2)
    with ctx.Pool(min(workers, len(jobs)), initializer=_init_worker, initargs=(counts, os.getpid())) as pool:
        results = pool.imap_unordered(collect_shard, jobs)
        for _ in jobs:
            while True:
                try:
                    entry = results.next(timeout=0.25)
                    break
                except mp.TimeoutError:
                    show(counts[0], counts[1])
            finished(entry)
            show(counts[0], counts[1])
