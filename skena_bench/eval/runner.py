"""The benchmark runner: an agent on a split, per-episode records first, aggregates after.

Episodes are dealt to worker processes up front, all of a scene's episodes to one
worker (so each world is built once), so no worker races ahead on short episodes;
an episode's agent seed depends only on its index, so the aggregates do not depend
on the number of workers.

Agents always run in worker processes that this process supervises, with one worker
too: whatever an agent does (raise, ``sys.exit``, ``os._exit``, hang, sleep), the run
records that episode as an error naming what happened, replaces the worker and goes
on. Workers append every finished episode to a sidecar log themselves, as it ends, so
a killed run (or a killed runner: workers die with it) resumes from the sidecar
(``resume=True``) without losing a finished episode. The results file is written
once, atomically, at the end; a lock file keeps two runs off the same output.
"""

from __future__ import annotations

import fcntl
import json
import multiprocessing as mp
import os
import platform
import queue
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

from tqdm import tqdm

import skena_bench
from skena_bench.agents import AgentInfo, EpisodeStart, PrivilegedAccess, make_agent
from skena_bench.config import RENDERERS, TASK_VERSION, TaskConfig
from skena_bench.dataset.splits import check_split
from skena_bench.dataset.store import Dataset
from skena_bench.env import SkeNaEnv, as_action
from skena_bench.eval.schema import SCHEMA_VERSION, validate
from skena_bench.metrics import EpisodeMeasure, aggregate

PACKAGES = ("numpy", "scipy", "pybullet", "gymnasium", "opencv-python-headless", "scikit-fmm", "torch", "pandas")
FATAL_EXIT = 70
"""Exit code of a worker that failed outside any episode (its traceback is on the fatal queue)."""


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
    """Worker processes (agents always run in a worker, also with 1)."""
    seed: int = 0
    """Episode ``i`` gives the agent seed ``seed + i`` (non-negative)."""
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
    step_timeout: float | None = 30.0
    """Seconds one ``agent.reset`` or ``agent.act`` call may take before the episode is a ``Timeout`` error."""
    episode_timeout: float | None = 600.0
    """Seconds one whole episode may take before it is a ``Timeout`` error."""
    allow_modified_data: bool = False
    """Run on data that does not match its manifest; the results are then marked not comparable."""

    def results_path(self) -> Path:
        """Where the results file goes."""
        if self.out:
            return Path(self.out)
        safe = Path(self.agent.rpartition(":")[2] or self.agent).stem.replace("/", "_")
        return Path("results") / f"{safe}_{self.split}.json"

    def identity(self) -> dict[str, Any]:
        """What a resumed run must share with the one it continues (with the agent's code and the data)."""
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

    def check(self) -> None:
        """RunError for a setting no run could use, before anything is read or written."""
        check_split(self.split)
        if not _is_int(self.workers) or self.workers < 1:
            raise RunError(f"--workers {self.workers!r}: give a whole number of at least 1")
        if not _is_int(self.seed) or self.seed < 0:
            raise RunError(f"--seed {self.seed!r}: give a whole number of at least 0 (episode i uses seed + i)")
        if self.episodes is not None and not _is_int(self.episodes):
            raise RunError(f"--episodes {self.episodes!r}: give a whole number")
        if not _is_int(self.resolution):
            raise RunError(f"--resolution {self.resolution!r}: give a whole number of pixels, e.g. 128")
        if self.renderer not in RENDERERS:
            raise RunError(f"unknown renderer {self.renderer!r}; choose one of {', '.join(RENDERERS)}")
        for name in ("step_timeout", "episode_timeout"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise RunError(f"--{name.replace('_', '-')} {value!r}: give a positive number of seconds")
        TaskConfig().with_resolution(self.resolution)  # refuses a size outside 32..640


class RunError(RuntimeError):
    """The run cannot start or had to stop; the message says what to do."""


class RunInterrupted(RunError):
    """The user interrupted the run (Ctrl-C); finished episodes are kept for ``--resume``."""

    exit_code = 130


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def sidecar_path(results: Path) -> Path:
    """The sidecar log beside a results file."""
    return results.with_name(results.name + ".partial.jsonl")


def lock_path(results: Path) -> Path:
    """The lock file beside a results file (holds the pid of the run writing it)."""
    return results.with_name(results.name + ".lock")


# -- the sidecar log: one JSON line per finished episode, appended by whoever finished it ----------


def append_line(path: Path, item: dict[str, Any]) -> None:
    """Append one JSON line with a single write under an exclusive lock, then fsync.

    Workers and the runner append to the same sidecar; one ``write`` per line under
    ``flock`` keeps lines whole, and a process killed mid-append leaves at most a
    cut last line, which ``read_sidecar(repair=True)`` removes.
    """
    data = (json.dumps(item) + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view) :]
        os.fsync(fd)
    finally:
        os.close(fd)  # releases the flock


def _parse_lines(data: bytes) -> Iterator[dict[str, Any]]:
    for line in data.splitlines():
        try:
            item = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(item, dict):
            yield item


def read_sidecar(path: Path, repair: bool = False) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    """(header, records) of a sidecar log.

    A last line cut short by a kill is ignored; with ``repair=True`` it is also cut off the
    file, so the next appended record starts on a line of its own.
    """
    if not path.exists():
        return None, []
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        data = data[: data.rfind(b"\n") + 1]
        if repair:
            os.truncate(path, len(data))
    header, records = None, []
    for item in _parse_lines(data):
        if "header" in item:
            header = item
        else:
            records.append(item)
    return header, records


class _SidecarTail:
    """The records appended to a sidecar since the last look."""

    def __init__(self, path: Path):
        self.path = path
        self.offset = path.stat().st_size

    def read(self) -> list[dict[str, Any]]:
        with open(self.path, "rb") as f:
            f.seek(self.offset)
            data = f.read()
        data = data[: data.rfind(b"\n") + 1]
        self.offset += len(data)
        return [item for item in _parse_lines(data) if "header" not in item]


@contextmanager
def output_lock(results: Path) -> Iterator[None]:
    """Hold the exclusive lock on ``results`` for one run; RunError when another run holds it."""
    path = lock_path(results)
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as exc:
            raise RunError(f"cannot write beside {results}: {exc.strerror}; choose another --out") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise RunError(
                f"another run (pid {owner}) is writing {results}; wait for it to end, or choose another --out"
            ) from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:  # else the previous holder removed the file between our open and our lock: try again
            break
        os.close(fd)
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    try:
        yield
    finally:
        path.unlink(missing_ok=True)
        os.close(fd)


# -- one episode, in a worker ------------------------------------------------------------------------


class EpisodeProgress:
    """Where a worker is, in shared memory the runner reads to enforce timeouts and to report a dead worker."""

    INDEX, STARTED, ACTING_SINCE, CALL, STEPS, PATH, COLLISIONS, DTG, STOPPED = range(9)
    SLOTS = 9
    CALLS = ("reset()", "act()")

    def __init__(self, slots: Any | None = None):
        """Over ``slots`` (a shared ``multiprocessing.Array`` of SLOTS doubles, set up by ``clear``) or a new list."""
        self.slots = slots if slots is not None else self.clear([0.0] * self.SLOTS)

    @classmethod
    def clear(cls, slots: Any) -> Any:
        """``slots`` set to 'no episode yet'."""
        slots[cls.INDEX] = -1
        return slots

    @property
    def index(self) -> int:
        """The episode being played (-1 before the first)."""
        return int(self.slots[self.INDEX])

    @property
    def steps(self) -> int:
        """Steps taken so far in the episode."""
        return int(self.slots[self.STEPS])

    def begin(self, index: int) -> None:
        s = self.slots
        s[self.STEPS] = s[self.PATH] = s[self.COLLISIONS] = s[self.STOPPED] = s[self.ACTING_SINCE] = 0.0
        s[self.DTG] = float("nan")
        s[self.STARTED] = time.monotonic()
        s[self.INDEX] = index

    @contextmanager
    def acting(self, call: int) -> Iterator[None]:
        """Around an agent call (0 reset, 1 act): the runner times it."""
        self.slots[self.CALL] = call
        self.slots[self.ACTING_SINCE] = time.monotonic()
        try:
            yield
        finally:
            self.slots[self.ACTING_SINCE] = 0.0

    def stepped(self, measure: EpisodeMeasure) -> None:
        s = self.slots
        s[self.PATH], s[self.COLLISIONS] = measure.path_length, measure.collisions
        s[self.DTG], s[self.STOPPED] = measure.distance_to_goal, float(measure.called_stop)
        s[self.STEPS] = measure.steps

    def measure(self, geodesic_distance: float, task: TaskConfig) -> EpisodeMeasure:
        """The episode's measure as far as the worker got."""
        s = self.slots
        return EpisodeMeasure(
            geodesic_distance=geodesic_distance,
            success_distance=task.success_distance,
            thresholds=task.success_thresholds,
            steps=int(s[self.STEPS]),
            path_length=float(s[self.PATH]),
            collisions=int(s[self.COLLISIONS]),
            called_stop=bool(s[self.STOPPED]),
            distance_to_goal=float(s[self.DTG]),
        )


def _action_error(agent_name: str, action: Any, step: int) -> str | None:
    if as_action(action) is not None:
        return None
    return (
        f"agent {agent_name!r} returned invalid action {action!r} at step {step}; "
        "actions are 0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT"
    )


def episode_record(
    episode, index: int, seed: int, result: dict[str, Any], wall_time: float, error: str | None
) -> dict[str, Any]:
    """The per-episode record of the results file, from an ``EpisodeMeasure.result``."""
    keys = ("success", "spl", "soft_spl", "soft_spl_paper", "dtg", "geodesic_distance", "path_length")
    return {
        "episode_id": episode.episode_id,
        "index": index,
        "scene_id": episode.scene_id,
        "seed": seed,
        **{k: float(result[k]) for k in keys},
        "steps": int(result["steps"]),
        "collisions": int(result["collisions"]),
        "called_stop": bool(result["called_stop"]),
        "success_at": {k: float(v) for k, v in result["success_at"].items()},
        "wall_time": wall_time,
        "error": error,
    }


def play_episode(
    env: SkeNaEnv,
    agent,
    info: AgentInfo,
    index: int,
    seed: int,
    recorder: Callable | None = None,
    progress: EpisodeProgress | None = None,
) -> dict[str, Any]:
    """Play split episode ``index``; the per-episode record (the agent's errors recorded, not raised)."""
    progress = progress or EpisodeProgress()
    t0 = time.perf_counter()
    progress.begin(index)
    obs, _ = env.reset(options={"episode_index": index})
    episode = env.episode
    assert episode is not None
    access = None
    if info.privileged:
        world = env.world
        access = PrivilegedAccess(
            scene=env.scene,
            geodesic=env.geodesic,
            true_pose=lambda: (*env.position, env.yaw),
            can_move=lambda x0, y0, x1, y1: not world.path_collides(x0, y0, x1, y1),
        )
    error = None
    frames = [obs["depth"].copy()] if recorder is not None else None
    try:
        with progress.acting(0):
            agent.reset(EpisodeStart(episode=episode, seed=seed, task=env.task, privileged=access))
        while True:
            with progress.acting(1):
                action = agent.act(obs)
            problem = _action_error(info.name, action, env.measure.steps + 1)
            if problem:
                raise ValueError(problem)
            obs, _, terminated, truncated, _ = env.step(int(action))
            progress.stepped(env.measure)
            if frames is not None:
                frames.append(obs["depth"].copy())  # copies: the agent may change the arrays it is given
            if terminated or truncated:
                break
    except BaseException as exc:  # noqa: BLE001 - an agent's SystemExit or KeyboardInterrupt is its error too
        error = f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=4)}"
    result = env.measure.result(aborted=error is not None)
    record = episode_record(episode, index, seed, result, time.perf_counter() - t0, error)
    if recorder is not None:
        recorder(env, record, frames)
    return record


def _die_with_parent(parent: int) -> None:
    """Ask the kernel to kill this worker when the runner dies (Linux); elsewhere the episode loop checks."""
    if sys.platform.startswith("linux"):
        import ctypes

        with suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # 1 = PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the runner died before the request took effect
        os._exit(0)


def _worker_main(config: EvalConfig, indices: list[int], side: str, slots, fatal, parent: int) -> None:
    """A worker process: play ``indices`` in order, appending each record to the sidecar as it ends."""
    _die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the runner, which then stops the workers
    progress = EpisodeProgress(slots)
    env = None
    try:
        env = SkeNaEnv(split=config.split, renderer=config.renderer, resolution=config.resolution, data=config.data)
        agent, info = make_agent(config.agent, config.checkpoint)
        recorder = None
        if config.record:
            from skena_bench.eval.record import EpisodeRecorder

            recorder = EpisodeRecorder(config.record, gif=config.record_gif)
        for index in indices:
            if os.getppid() != parent:
                return
            record = play_episode(env, agent, info, index, config.seed + index, recorder, progress)
            append_line(Path(side), record)
            if record["error"] and config.fail_fast:
                return  # the runner stops the run; play nothing more
    except BaseException:  # noqa: BLE001 - outside an episode nothing may pass silently
        fatal.put(traceback.format_exc())
        fatal.close()
        fatal.join_thread()
        os._exit(FATAL_EXIT)
    finally:
        if env is not None:
            env.close()


# -- the runner's side: supervise workers ------------------------------------------------------------


@dataclass
class _Worker:
    quota: list[int]
    """Indices this worker still has to play, in order."""
    process: Any = None
    progress: EpisodeProgress | None = None
    """The worker's shared progress slots."""
    deaths_before_an_episode: int = 0
    """Consecutive ends without having started an unfinished episode (a worker that cannot even start)."""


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


def _describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"was killed by signal {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with code {code}"


@dataclass
class _Supervisor:
    """Runs quotas in worker processes; records episodes whose worker died or ran past a timeout."""

    config: EvalConfig
    side: Path
    episodes: Sequence[Any]
    """The split's episodes (for the record of an episode a worker could not finish)."""
    on_record: Callable[[dict[str, Any]], None]
    poll: float = 0.05
    task: TaskConfig = field(default_factory=TaskConfig)

    def run(self, quotas: list[list[int]]) -> None:
        ctx = mp.get_context("spawn")
        self._ctx, self._fatal = ctx, ctx.Queue()
        tail = _SidecarTail(self.side)
        finished: set[int] = set()
        workers = [self._start(_Worker(q)) for q in quotas if q]

        def collect() -> None:
            for record in tail.read():
                finished.add(record["index"])
                self.on_record(record)

        try:
            while workers:
                collect()
                for w in list(workers):
                    w.quota = [i for i in w.quota if i not in finished]
                    overdue = self._overdue(w)
                    if overdue is None and w.process.exitcode is None:
                        continue
                    if overdue is not None:
                        w.process.kill()
                    w.process.join()
                    collect()  # what it finished just before it ended
                    w.quota = [i for i in w.quota if i not in finished]
                    if w.process.exitcode == FATAL_EXIT:
                        raise RunError(f"a worker failed outside an episode:\n{self._fatal_message()}")
                    if w.quota:
                        self._abort_current(w, overdue or self._died(w))
                    if w.quota:
                        self._start(w)
                    else:
                        workers.remove(w)
                time.sleep(self.poll)
            collect()  # the records this process wrote for the last workers' aborted episodes
        finally:
            for w in workers:
                if w.process.is_alive():
                    w.process.kill()
                w.process.join()

    def _start(self, w: _Worker) -> _Worker:
        slots = EpisodeProgress.clear(self._ctx.Array("d", EpisodeProgress.SLOTS, lock=False))
        w.progress = EpisodeProgress(slots)
        w.process = self._ctx.Process(
            target=_worker_main,
            args=(self.config, list(w.quota), str(self.side), slots, self._fatal, os.getpid()),
            daemon=True,
        )
        w.process.start()
        return w

    def _overdue(self, w: _Worker) -> str | None:
        """Why the worker's current episode is out of time, or None."""
        p, now = w.progress, time.monotonic()
        if p.index < 0 or w.process.exitcode is not None:
            return None
        step, episode = self.config.step_timeout, self.config.episode_timeout
        acting = p.slots[p.ACTING_SINCE]
        if step is not None and acting and now - acting > step:
            call = p.CALLS[int(p.slots[p.CALL])]
            return (
                f"Timeout: the agent's {call} call at step {p.steps + 1} ran past --step-timeout {step:g} s; "
                "the worker was stopped and the run went on"
            )
        if episode is not None and now - p.slots[p.STARTED] > episode:
            return (
                f"Timeout: the episode ran past --episode-timeout {episode:g} s (at step {p.steps}); "
                "the worker was stopped and the run went on"
            )
        return None

    def _died(self, w: _Worker) -> str:
        return (
            f"WorkerDied: the worker process {_describe_exit(w.process.exitcode)} while playing this episode "
            f"(at step {w.progress.steps + 1}); the agent or a library it calls ended the process "
            "(os._exit, a crash, a signal). The run went on with a new worker"
        )

    def _abort_current(self, w: _Worker, reason: str) -> None:
        """Record the episode the worker was playing as an error and drop it from its quota.

        A worker that ended between episodes (none of its unfinished ones begun) is only restarted,
        a few times, so a worker that cannot even start stops the run instead of looping.
        """
        p = w.progress
        if p.index not in w.quota:
            w.deaths_before_an_episode += 1
            if w.deaths_before_an_episode >= 3:
                raise RunError(f"a worker ended three times before playing an episode; last: {reason}")
            return
        w.deaths_before_an_episode = 0
        episode = self.episodes[p.index]
        result = p.measure(episode.geodesic_distance, self.task).result(aborted=True)
        wall = time.monotonic() - p.slots[p.STARTED]
        append_line(self.side, episode_record(episode, p.index, self.config.seed + p.index, result, wall, reason))
        w.quota.remove(p.index)

    def _fatal_message(self) -> str:
        try:
            return self._fatal.get(timeout=5.0)
        except queue.Empty:
            return "(the worker left no message)"


# -- the run ---------------------------------------------------------------------------------------------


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


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_json_atomic(data: dict[str, Any], path: Path) -> Path:
    """Write JSON through a temporary file and a rename: a crash never leaves half a file.

    The file gets the permissions any new file gets under the umask (mkstemp alone would make it 0600).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=1)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.chmod(tmp, 0o666 & ~_umask())
    os.replace(tmp, path)
    return path


def _probe_agent(config: EvalConfig) -> AgentInfo:
    """The agent's description, loading it once here so a bad name or checkpoint fails before any work."""
    try:
        return make_agent(config.agent, config.checkpoint)[1]
    except SystemExit as exc:
        raise RunError(f"agent {config.agent!r} called sys.exit({exc.code!r}) while it was being created") from None
    except (ValueError, FileNotFoundError, TypeError):
        raise
    except Exception as exc:
        raise RunError(f"agent {config.agent!r} failed while being created: {type(exc).__name__}: {exc}") from exc


def _check_output(path: Path) -> None:
    """RunError unless ``path`` can be a results file: not a directory, in a directory we can write."""
    if path.is_dir():
        raise RunError(f"--out {path} is a directory; give a file name, e.g. {path / 'results.json'}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunError(f"cannot create {path.parent} for the results: {exc.strerror}; choose another --out") from None
    if not os.access(path.parent, os.W_OK):
        raise RunError(f"cannot write to {path.parent}; choose another --out")


def _resume_mismatch(found: dict[str, Any], expected: dict[str, Any]) -> str:
    diffs = []
    for key in sorted(set(found) | set(expected)):
        a, b = found.get(key), expected.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            diffs += [f"{key}.{k}: {a.get(k)!r} then, {b.get(k)!r} now" for k in sorted(set(a) | set(b))
                      if a.get(k) != b.get(k)]  # fmt: skip
        elif a != b:
            diffs.append(f"{key}: {a!r} then, {b!r} now")
    return "; ".join(diffs)


def run_eval(config: EvalConfig, progress: bool = True) -> tuple[dict[str, Any], Path]:
    """Evaluate; (results, path). Raises RunError when the run cannot start or stopped early."""
    config.check()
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
    data_check = dataset.check_split(config.split)
    if data_check.modified and not config.allow_modified_data:
        listed = ", ".join(str(dataset.root / f) for f in data_check.modified[:3])
        more = f" and {len(data_check.modified) - 3} more" if len(data_check.modified) > 3 else ""
        raise RunError(
            f"the data of {config.split} does not match its manifest: {listed}{more} "
            f"{'differs from its' if len(data_check.modified) == 1 else 'differ from their'} sha256. "
            "Restore the dataset (`skena-bench dataset verify` names every file), or pass --allow-modified-data "
            "to run anyway with results marked not comparable"
        )
    agent_info = _probe_agent(config)
    path = config.results_path()
    _check_output(path)
    identity = {**config.identity(), "agent_code": agent_info.code_identity(), "split_hash": data_check.split_hash}
    with output_lock(path):
        if path.exists() and not config.overwrite:
            raise RunError(f"{path} already exists; pass --overwrite to replace it or --out to write elsewhere")
        side = sidecar_path(path)
        header, done = read_sidecar(side, repair=True)
        if done:
            if not config.resume:
                raise RunError(f"a partial run is saved in {side}; pass --resume to continue it, or delete the file")
            if header is None or header["header"] != identity:
                what = _resume_mismatch(header["header"], identity) if header else "it has no header"
                raise RunError(
                    f"{side} belongs to a different run ({what}); resume it with the same agent code, checkpoint, "
                    "data and settings, or delete it to start afresh"
                )
        else:  # nothing finished yet: start afresh
            header = None
            side.unlink(missing_ok=True)
        started = header["start_time"] if header else datetime.now(timezone.utc).isoformat()
        if header is None:
            append_line(side, {"header": identity, "start_time": started})
        results = _play(config, view, n, done, side, agent_info, progress)
        results.update(
            dataset={
                "name": dataset.manifest["name"],
                "version": dataset.version,
                "hash": dataset.hash,
                "split_hash": data_check.split_hash,
                "split_episodes": total,
                "comparable": not data_check.modified,
                **({"modified_files": list(data_check.modified)} if data_check.modified else {}),
            },
            start_time=started,
            end_time=datetime.now(timezone.utc).isoformat(),
        )
        validate(results)
        write_json_atomic(results, path)
        side.unlink()
    return results, path


def _play(
    config: EvalConfig, view, n: int, done: list[dict[str, Any]], side: Path, agent_info: AgentInfo, progress: bool
) -> dict[str, Any]:
    """Play the episodes not yet in the sidecar; the results file's content (dataset and times left out)."""
    done = [r for r in done if r["index"] < n]
    finished = {r["index"] for r in done}
    pending = [i for i in range(n) if i not in finished]
    records = list(done)
    bar = tqdm(total=n, initial=len(done), desc=f"{agent_info.name} on {config.split}", unit="ep", disable=not progress)

    def on_record(record: dict[str, Any]) -> None:
        records.append(record)
        errors = sum(1 for r in records if r["error"])
        bar.update()
        bar.set_postfix(
            SR=f"{100 * sum(r['success'] for r in records) / len(records):.1f}",
            SPL=f"{100 * sum(r['spl'] for r in records) / len(records):.1f}",
            errors=errors,
        )
        if record["error"] and config.fail_fast:
            raise RunError(
                f"episode {record['episode_id']} failed and --fail-fast is set:\n{record['error']}\n"
                f"{len(records)} finished episodes are kept in {side}; rerun with --resume to go on"
            )

    scene_of = {i: view.episodes[i].scene_id for i in pending}
    supervisor = _Supervisor(config, side, view.episodes, on_record)
    try:
        supervisor.run(quotas_by_scene(pending, scene_of, config.workers))
    except KeyboardInterrupt:
        raise RunInterrupted(
            f"interrupted; {len(records)} finished episodes are kept in {side}; rerun with --resume to go on"
        ) from None
    finally:
        bar.close()
    records.sort(key=lambda r: r["index"])
    agg = aggregate(records)
    agg["errors"] = sum(1 for r in records if r["error"])
    return {
        "schema_version": SCHEMA_VERSION,
        "benchmark": {"name": "skena-bench", "version": skena_bench.__version__},
        "task": {"version": TASK_VERSION, "config": TaskConfig().with_resolution(config.resolution).to_dict()},
        "split": config.split,
        "agent": asdict(agent_info),
        "run": {
            "seed": config.seed,
            "episodes_requested": n,
            "workers": config.workers,
            "renderer": config.renderer,
            "resolution": config.resolution,
            "resumed": bool(done),
            "step_timeout": config.step_timeout,
            "episode_timeout": config.episode_timeout,
            "allow_modified_data": config.allow_modified_data,
        },
        "environment": _environment(),
        "aggregates": agg,
        "episodes": records,
    }
