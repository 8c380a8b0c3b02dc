"""One episode played by an agent, wherever it runs: the function every backend calls.

``play_quota`` plays a list of split episodes in one process, appending each record to
the sidecar as it ends; ``play_episode`` is one of them. The env lives in that process; an
unprivileged agent lives in a process of its own (``agent_process.AgentProcess``) and is sent
only each observation and the ``EpisodeStart``. ``EpisodeProgress`` is where a player stands
(episode, step, time of the current agent call, the agent's process group), kept in memory the
supervising process can read, so timeouts and dead workers are recorded per episode.
"""

from __future__ import annotations

import dataclasses
import os
import time
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from skena_bench.agents import AgentInfo, EpisodeStart, PrivilegedAccess, make_agent
from skena_bench.config import TaskConfig
from skena_bench.core import as_action
from skena_bench.env import SkeNaEnv
from skena_bench.eval.agent_process import AgentCallError, AgentDied, AgentProcess, blank_observation
from skena_bench.eval.config import EvalConfig
from skena_bench.eval.schema import EpisodeRecord
from skena_bench.eval.sidecar import append_line
from skena_bench.metrics import EpisodeMeasure


class EpisodeProgress:
    """Where a worker is, in shared memory the runner reads to enforce timeouts and to report a dead worker."""

    INDEX, STARTED, ACTING_SINCE, CALL, STEPS, PATH, COLLISIONS, DTG, STOPPED, AGENT_GROUP = range(10)
    SLOTS = 10
    CALLS = ("reset()", "act()", "trace()")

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
    def agent_group(self) -> int:
        """The process group of the worker's agent process (0: none), which the runner kills with the worker."""
        return int(self.slots[self.AGENT_GROUP])

    @agent_group.setter
    def agent_group(self, pgid: int) -> None:
        self.slots[self.AGENT_GROUP] = pgid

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
        """Around an agent call (0 reset, 1 act, 2 trace): the runner times it."""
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
    episode,
    index: int,
    seed: int,
    result: dict[str, Any],
    wall_time: float,
    error: str | None,
    sketch_sha256: str | None = None,
) -> EpisodeRecord:
    """The per-episode record of the results file, from an ``EpisodeMeasure.result``."""
    return EpisodeRecord(
        episode_id=episode.episode_id,
        index=index,
        scene_id=episode.scene_id,
        seed=seed,
        success=float(result["success"]),
        spl=float(result["spl"]),
        soft_spl=float(result["soft_spl"]),
        soft_spl_paper=float(result["soft_spl_paper"]),
        dtg=float(result["dtg"]),
        geodesic_distance=float(result["geodesic_distance"]),
        path_length=float(result["path_length"]),
        steps=int(result["steps"]),
        collisions=int(result["collisions"]),
        called_stop=bool(result["called_stop"]),
        success_at={k: float(v) for k, v in result["success_at"].items()},
        wall_time=wall_time,
        error=error,
        sketch_sha256=sketch_sha256,
    )


def fetch_trace(agent, progress: EpisodeProgress) -> tuple[Any, str | None]:
    """(what the agent's optional ``trace()`` returns, None) after an episode, or (None, why it failed).

    Called only when the episode is recorded, after its last step and before the next ``reset``, timed like any
    agent call; an agent without ``trace`` gives (None, None). A failing ``trace()`` never fails the episode:
    its error goes into the trace file instead.
    """
    trace = getattr(agent, "trace", None)
    if not callable(trace):
        return None, None
    try:
        with progress.acting(2):
            return trace(), None
    except AgentCallError as exc:
        return None, exc.text.partition("\n")[0]
    except BaseException as exc:  # noqa: BLE001 - as in act(): an agent's SystemExit is its error too
        return None, f"{type(exc).__name__}: {exc}"


def shown_sketch_sha256(env: SkeNaEnv) -> str | None:
    """sha256 of the sketch file the env showed in its current episode: the user's drawing with
    ``user_sketches``, else the split's file of the episode whose sketch was shown (another one under the
    sketch-shuffle control); None where no file was shown (fresh or train episodes)."""
    if env.user_sketches is not None:
        from skena_bench.sketch.user import user_sketch_sha256

        return user_sketch_sha256(env.user_sketches, env.split, env.episode.episode_id)
    shown = env.sketch_episode or env.episode
    if env.dataset is None or shown is None or "sketch_file" not in shown.info:
        return None
    return env.dataset.manifest.files.get(shown.info["sketch_file"])


def play_episode(
    env: SkeNaEnv,
    agent,
    info: AgentInfo,
    index: int,
    seed: int,
    recorder: Callable | None = None,
    progress: EpisodeProgress | None = None,
) -> dict[str, Any]:
    """Play split episode ``index``; the per-episode record (the agent's errors recorded, not raised).

    ``agent`` is an ``AgentProcess`` (or, for a privileged agent, the agent itself, in this process).

    With a ``recorder`` it is called after the episode as ``recorder(env, record, depth_frames, poses=...,
    trace=..., trace_error=...)``: ``poses`` are the true world (x, y, yaw) before every ``act()`` call and at
    the end; ``trace`` is what the agent's optional ``trace()`` returned and ``trace_error`` why it failed
    (both None for an agent without one; see ``fetch_trace``).
    """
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
    poses = [(*env.position, env.yaw)] if recorder is not None else None
    try:
        with progress.acting(0):
            agent.reset(EpisodeStart(episode_id=episode.episode_id, seed=seed, task=env.task, privileged=access))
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
                poses.append((*env.position, env.yaw))
            if terminated or truncated:
                break
    except AgentDied as exc:
        error = f"{exc.text}, at step {env.measure.steps + 1}; the run went on with a new agent process"
    except AgentCallError as exc:  # raised in the agent's process: its own exception and traceback
        error = exc.text
    except BaseException as exc:  # noqa: BLE001 - an agent's SystemExit or KeyboardInterrupt is its error too
        error = f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=4)}"
    result = env.measure.result(aborted=error is not None)
    sketch = shown_sketch_sha256(env)
    record = episode_record(episode, index, seed, result, time.perf_counter() - t0, error, sketch)
    if recorder is not None:
        trace, trace_error = fetch_trace(agent, progress)  # in this process, before the next reset clears it
        recorder(env, record, frames, poses=poses, trace=trace, trace_error=trace_error)
    return record


def play_quota(
    config: EvalConfig, indices: list[int], sidecar: Path, progress: EpisodeProgress, parent: int | None = None
) -> None:
    """Play ``indices`` in order in this process, appending each record to ``sidecar`` as it ends.

    Stops early when ``parent`` (a pid) is no longer this process's parent, or after an error with
    ``config.fail_fast``. Errors outside an episode (the env or the agent cannot be built) propagate.
    """
    env = SkeNaEnv(env_spec=config.env_spec())
    agent = None
    try:
        recorder = None
        if config.record:
            from skena_bench.eval.record import EpisodeRecorder

            recorder = EpisodeRecorder(config.record, gif=config.record_gif)
        for index in indices:
            if parent is not None and os.getppid() != parent:
                return
            if agent is None or not agent.alive():  # first, or the last one ended its process
                agent, info = start_agent(config, env, progress)
            record = play_episode(env, agent, info, index, config.seed + index, recorder, progress)
            append_line(sidecar, record)
            if record["error"] and config.fail_fast:
                return  # the runner stops the run; play nothing more
    finally:
        if agent is not None:
            agent.close()
        env.close()


class _InProcess:
    """A privileged agent, played in the worker's own process (it is the maintainers' code, and it reads the
    env's ground truth); the same surface as an ``AgentProcess``."""

    def __init__(self, agent):
        self.agent = agent
        self.reset, self.act = agent.reset, agent.act
        if callable(getattr(agent, "trace", None)):
            self.trace = agent.trace

    def alive(self) -> bool:
        return True

    def close(self) -> None:
        pass


def start_agent(config: EvalConfig, env: SkeNaEnv, progress: EpisodeProgress) -> tuple[Any, AgentInfo]:
    """The run's agent, ready to play (built and warmed up under ``config.init_timeout``), and its description.

    A privileged agent runs here, beside the env; any other in a process of its own, whose process group
    ``progress`` holds so that the runner can end it with this worker.
    """
    from skena_bench.agents import is_privileged

    if is_privileged(config.agent):
        agent, info = make_agent(config.agent, config.checkpoint)
        return _InProcess(agent), info
    start = EpisodeStart(episode_id="warm-up", seed=0, task=env.task)
    warmup = (start, blank_observation(env.observation_space))
    agent = AgentProcess(config.agent, config.checkpoint, config.init_timeout, warmup=warmup)
    progress.agent_group = agent.pgid
    return agent, dataclasses.replace(agent.info, privileged=False)  # the registry's word, not the agent's


def aborted_record(episode, index: int, seed: int, progress: EpisodeProgress, task: TaskConfig, reason: str):
    """The record of an episode its player could not finish (a dead worker, a timeout): a failure with ``reason``."""
    result = progress.measure(episode.geodesic_distance, task).result(aborted=True)
    return episode_record(episode, index, seed, result, time.monotonic() - progress.slots[progress.STARTED], reason)
