"""The benchmark runner: an agent on a split, per-episode records first, aggregates after.

Episodes are dealt to worker processes up front, all of a scene's episodes to one
worker (so each world is built once), so no worker races ahead on short episodes;
an episode's agent seed depends only on its index, so the aggregates do not depend
on the number of workers. Every finished episode is appended to a sidecar log as it
ends; a run that is killed resumes from it (``resume=True``) without losing a
finished episode.
The results file is written once, atomically, at the end.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import platform
import queue
import subprocess
import tempfile
import time
import traceback
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

from tqdm import tqdm

import skena_bench
from skena_bench.agents import EpisodeStart, PrivilegedAccess, make_agent
from skena_bench.config import RENDERERS, TASK_VERSION, TaskConfig
from skena_bench.dataset.splits import check_split
from skena_bench.dataset.store import Dataset
from skena_bench.env import SkeNaEnv, as_action
from skena_bench.eval.schema import SCHEMA_VERSION, validate
from skena_bench.metrics import aggregate

PACKAGES = ("numpy", "scipy", "pybullet", "gymnasium", "opencv-python-headless", "scikit-fmm", "torch", "pandas")


@dataclass(frozen=True)
class EvalConfig:
    """Everything that defines an evaluation run."""

    agent: str
    """Registered name, ``package.module:Class`` or ``path/to/file.py:Class``."""
    split: str
    """A val split (or ``train``, if materialised)."""
    episodes: int | None = None
    """Evaluate the split's first N episodes in its fixed order (None: all)."""
    workers: int = 1
    """Worker processes."""
    seed: int = 0
    """Episode ``i`` gives the agent seed ``seed + i``."""
    out: str | None = None
    """Results file (default ``results/<agent>_<split>.json``)."""
    resume: bool = False
    """Continue a killed run from its sidecar log."""
    overwrite: bool = False
    """Replace an existing results file."""
    renderer: str = "tiny"
    """PyBullet renderer."""
    resolution: int = 128
    """Depth camera resolution."""
    checkpoint: str | None = None
    """Passed to the agent's constructor as ``checkpoint=``."""
    fail_fast: bool = False
    """Stop at the first agent error instead of recording it and going on."""
    record: str | None = None
    """Directory for per-episode pictures (path over the layout beside the sketch)."""
    record_gif: bool = False
    """With ``record``: also an animated GIF of the depth frames per episode."""
    data: str | None = None
    """Dataset directory (default: the embedded one)."""

    def results_path(self) -> Path:
        """Where the results file goes."""
        if self.out:
            return Path(self.out)
        safe = Path(self.agent.rpartition(":")[2] or self.agent).stem.replace("/", "_")
        return Path("results") / f"{safe}_{self.split}.json"

    def identity(self) -> dict[str, Any]:
        """What a resumed run must share with the one it continues."""
        return {
            "agent": self.agent,
            "split": self.split,
            "episodes": self.episodes,
            "seed": self.seed,
            "renderer": self.renderer,
            "resolution": self.resolution,
            "checkpoint": self.checkpoint,
            "data": self.data,
        }


class RunError(RuntimeError):
    """The run cannot start or had to stop; the message says what to do."""


def sidecar_path(results: Path) -> Path:
    """The sidecar log beside a results file."""
    return results.with_name(results.name + ".partial.jsonl")


def _action_error(agent_name: str, action: Any, step: int) -> str | None:
    if as_action(action) is not None:
        return None
    return (
        f"agent {agent_name!r} returned invalid action {action!r} at step {step}; "
        "actions are 0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT"
    )


def play_episode(env: SkeNaEnv, agent, agent_name: str, privileged: bool, index: int, seed: int, recorder=None):
    """Play split episode ``index``; the per-episode record (errors recorded, not raised)."""
    t0 = time.perf_counter()
    obs, _ = env.reset(options={"episode_index": index})
    episode = env.episode
    assert episode is not None
    access = None
    if privileged:
        world = env.world
        access = PrivilegedAccess(
            scene=env.scene,
            geodesic=env.geodesic,
            true_pose=lambda: (*env.position, env.yaw),
            can_move=lambda x0, y0, x1, y1: not world.path_collides(x0, y0, x1, y1),
        )
    error = None
    info: dict[str, Any] = {}
    frames = [obs["depth"]] if recorder is not None else None
    try:
        agent.reset(EpisodeStart(episode=episode, seed=seed, task=env.task, privileged=access))
        while True:
            action = agent.act(obs)
            problem = _action_error(agent_name, action, env._measure.steps + 1)
            if problem:
                raise ValueError(problem)
            obs, _, terminated, truncated, info = env.step(int(action))
            if frames is not None:
                frames.append(obs["depth"])
            if terminated or truncated:
                break
    except Exception as exc:  # the agent's failure is recorded, the run goes on
        error = f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=4)}"
        info = env._measure.result()
        info.update(success=0.0, spl=0.0, success_at={k: 0.0 for k in info["success_at"]})
    record = {
        "episode_id": episode.episode_id,
        "index": index,
        "scene_id": episode.scene_id,
        "seed": seed,
        **{k: float(info[k]) for k in ("success", "spl", "soft_spl", "dtg", "geodesic_distance", "path_length")},
        "steps": int(info["steps"]),
        "collisions": int(info["collisions"]),
        "called_stop": bool(info["called_stop"]),
        "success_at": {k: float(v) for k, v in info["success_at"].items()},
        "wall_time": time.perf_counter() - t0,
        "error": error,
    }
    if recorder is not None:
        recorder(env, record, frames)
    return record


def _episodes(config: EvalConfig, indices: list[int], stop=None) -> Iterator[dict[str, Any]]:
    """Records of ``indices`` played in this process, one at a time."""
    env = SkeNaEnv(split=config.split, renderer=config.renderer, resolution=config.resolution, data=config.data)
    agent, info = make_agent(config.agent, config.checkpoint)
    recorder = None
    if config.record:
        from skena_bench.eval.record import EpisodeRecorder

        recorder = EpisodeRecorder(config.record, gif=config.record_gif)
    try:
        for index in indices:
            if stop is not None and stop.is_set():
                return
            yield play_episode(env, agent, info.name, info.privileged, index, config.seed + index, recorder)
    finally:
        env.close()


def _worker(config: EvalConfig, indices: list[int], out: mp.Queue, stop) -> None:
    try:
        for record in _episodes(config, indices, stop):
            out.put(("record", record))
    except Exception:
        out.put(("fatal", traceback.format_exc()))
    out.put(("done", None))


def quotas_by_scene(pending: list[int], scene_of: dict[int, str], workers: int) -> list[list[int]]:
    """Episode indices per worker, fixed before anything runs.

    All episodes of a scene go to the same worker, one scene after another, so each
    worker builds each of its worlds once; scenes are dealt, in order of first
    appearance, to the worker with the fewest episodes so far.
    """
    by_scene: dict[str, list[int]] = {}
    for i in pending:
        by_scene.setdefault(scene_of[i], []).append(i)
    quotas: list[list[int]] = [[] for _ in range(max(1, workers))]
    for indices in by_scene.values():
        min(quotas, key=len).extend(indices)
    return quotas


def _run_workers(config: EvalConfig, quotas: list[list[int]]) -> Iterator[dict[str, Any]]:
    """Records from one process per quota (in this process when there is one quota)."""
    if len(quotas) == 1:
        yield from _episodes(config, quotas[0])
        return
    ctx = mp.get_context("spawn")
    out: mp.Queue = ctx.Queue()
    stop = ctx.Event()
    procs = [ctx.Process(target=_worker, args=(config, q, out, stop), daemon=True) for q in quotas if q]
    for p in procs:
        p.start()
    running = len(procs)
    try:
        while running:
            try:
                kind, payload = out.get(timeout=5.0)
            except queue.Empty:
                if not any(p.is_alive() for p in procs):
                    raise RunError("every worker died without finishing; see the messages above") from None
                continue
            if kind == "record":
                yield payload
            elif kind == "fatal":
                raise RunError(f"a worker failed outside an episode:\n{payload}")
            else:
                running -= 1
    finally:
        stop.set()
        for p in procs:
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()


def read_sidecar(path: Path) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    """(header, records) of a sidecar log; a line cut short by a kill is ignored.

    The header is ``{"header": run identity, "start_time": ...}``.
    """
    if not path.exists():
        return None, []
    header, records = None, []
    for line in path.read_text().splitlines():
        try:
            item = json.loads(line)
        except json.JSONDecodeError:
            continue
        if "header" in item:
            header = item
        else:
            records.append(item)
    return header, records


def _append(f, item: dict[str, Any]) -> None:
    f.write(json.dumps(item) + "\n")
    f.flush()
    os.fsync(f.fileno())


def _git_commit() -> str | None:
    try:
        root = Path(skena_bench.__file__).resolve().parent.parent
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        if out.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()  # fmt: skip
        return out.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def _environment() -> dict[str, Any]:
    packages = {}
    for name in PACKAGES:
        try:
            packages[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            packages[name] = None
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "packages": packages,
        "git_commit": _git_commit(),
    }


def write_json_atomic(data: dict[str, Any], path: Path) -> Path:
    """Write JSON through a temporary file and a rename: a crash never leaves half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=1)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def run_eval(config: EvalConfig, progress: bool = True) -> tuple[dict[str, Any], Path]:
    """Evaluate; (results, path). Raises RunError when the run cannot start or stopped early."""
    check_split(config.split)
    if config.workers < 1:
        raise RunError("--workers must be at least 1")
    if config.renderer not in RENDERERS:
        raise RunError(f"unknown renderer {config.renderer!r}; choose one of {', '.join(RENDERERS)}")
    TaskConfig().with_resolution(config.resolution)  # refuses a bad resolution before anything is written
    dataset = Dataset(config.data)
    view = dataset.split(config.split)
    total = len(view)
    n = total if config.episodes is None else config.episodes
    if not 1 <= n <= total:
        raise RunError(f"--episodes {config.episodes} is outside 1..{total} for {config.split}")
    if dataset.manifest["task_version"] != TASK_VERSION:
        raise RunError(
            f"{dataset.version} was built for task v{dataset.manifest['task_version']}, this is v{TASK_VERSION}"
        )
    _, agent_info = make_agent(config.agent, config.checkpoint)  # fail early on a bad name or checkpoint
    path = config.results_path()
    if path.exists() and not config.overwrite:
        raise RunError(f"{path} already exists; pass --overwrite to replace it or --out to write elsewhere")
    side = sidecar_path(path)
    header, done = read_sidecar(side)
    if done:
        if not config.resume:
            raise RunError(f"a partial run is saved in {side}; pass --resume to continue it, or delete the file")
        if header is None or header["header"] != config.identity():
            found = header["header"] if header else "no header"
            raise RunError(f"{side} belongs to a different run ({found}); delete it or choose another --out")
    else:  # nothing finished yet: start afresh
        header = None
        side.unlink(missing_ok=True)
    done = [r for r in done if r["index"] < n]
    finished = {r["index"] for r in done}
    pending = [i for i in range(n) if i not in finished]
    started = header["start_time"] if header else datetime.now(timezone.utc).isoformat()
    side.parent.mkdir(parents=True, exist_ok=True)
    records = list(done)
    errors = sum(1 for r in records if r["error"])
    bar = tqdm(total=n, initial=len(done), desc=f"{agent_info.name} on {config.split}", unit="ep", disable=not progress)
    with open(side, "a") as f:
        if header is None:
            _append(f, {"header": config.identity(), "start_time": started})
        scene_of = {i: view.episodes[i].scene_id for i in pending}
        for record in _run_workers(config, quotas_by_scene(pending, scene_of, config.workers)):
            _append(f, record)
            records.append(record)
            sr = 100 * sum(r["success"] for r in records) / len(records)
            spl = 100 * sum(r["spl"] for r in records) / len(records)
            bar.update()
            bar.set_postfix(SR=f"{sr:.1f}", SPL=f"{spl:.1f}", errors=errors)
            if record["error"]:
                errors += 1
                if config.fail_fast:
                    bar.close()
                    raise RunError(
                        f"episode {record['episode_id']} failed and --fail-fast is set:\n{record['error']}\n"
                        f"{len(records)} finished episodes are kept in {side}; rerun with --resume to go on"
                    )
    bar.close()
    records.sort(key=lambda r: r["index"])
    agg = aggregate(records)
    agg["errors"] = sum(1 for r in records if r["error"])
    results = {
        "schema_version": SCHEMA_VERSION,
        "benchmark": {"name": "skena-bench", "version": skena_bench.__version__},
        "task": {"version": TASK_VERSION, "config": TaskConfig().with_resolution(config.resolution).to_dict()},
        "dataset": {"name": dataset.manifest["name"], "version": dataset.version, "hash": dataset.hash},
        "split": config.split,
        "agent": asdict(agent_info),
        "run": {
            "seed": config.seed,
            "episodes_requested": n,
            "workers": config.workers,
            "renderer": config.renderer,
            "resolution": config.resolution,
            "resumed": bool(done),
        },
        "environment": _environment(),
        "start_time": started,
        "end_time": datetime.now(timezone.utc).isoformat(),
        "aggregates": agg,
        "episodes": records,
    }
    validate(results)
    write_json_atomic(results, path)
    side.unlink()
    return results, path
