"""Episodes played by an agent, wherever they run: the functions every backend calls.

``play_quota`` plays a list of split episodes in one process, ``--batch`` K of them at a time in lockstep
(``LockstepPlayer``: K envs, one agent asked for the K actions in one call), appending each record to the
sidecar as it ends; ``play_episode`` is one episode of it. The envs live in that process; an unprivileged agent
lives in a process of its own (``agent_process.AgentProcess``) and is sent only each observation and the
``EpisodeStart``. ``EpisodeProgress`` is where a player stands (per slot the episode and its step; the current
agent call; the agent's process group), kept in memory the supervising process can read, so timeouts and dead
workers are recorded per episode.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from skena_bench.agents import AgentInfo, EpisodeStart, PrivilegedAccess, make_agent
from skena_bench.config import TaskConfig
from skena_bench.env import SkeNaEnv
from skena_bench.eval.agent_process import AgentCallError, AgentDied, AgentProcess, blank_observation
from skena_bench.eval.batching import batched
from skena_bench.eval.config import EvalConfig
from skena_bench.eval.schema import EpisodeRecord
from skena_bench.eval.sidecar import append_line
from skena_bench.metrics import EpisodeMeasure


class EpisodeProgress:
    """Where a worker is, in shared memory the runner reads to enforce timeouts and to report a dead worker: per slot
    (one of the ``batch`` episodes it plays in lockstep) the episode, its start time and how far it got; for the
    worker the agent call in progress and the agent's process group."""

    ACTING_SINCE, CALL, AGENT_GROUP = range(3)
    HEAD = 3
    INDEX, STARTED, STEPS, PATH, COLLISIONS, DTG, STOPPED = range(7)
    PER_SLOT = 7
    CALLS = ("reset()", "act()", "trace()")

    def __init__(self, slots: Any | None = None, batch: int = 1):
        """Over ``slots`` (a shared ``multiprocessing.Array`` of ``size(batch)`` doubles, set up by ``clear``) or a
        new list."""
        self.batch = batch
        self.slots = slots if slots is not None else self.clear([0.0] * self.size(batch), batch)

    @classmethod
    def size(cls, batch: int) -> int:
        """Doubles needed for a worker of ``batch`` slots."""
        return cls.HEAD + cls.PER_SLOT * batch

    @classmethod
    def clear(cls, slots: Any, batch: int = 1) -> Any:
        """``slots`` set to 'no episode yet' in every slot."""
        for slot in range(batch):
            slots[cls.HEAD + slot * cls.PER_SLOT + cls.INDEX] = -1
        return slots

    def _at(self, slot: int, field: int) -> int:
        return self.HEAD + slot * self.PER_SLOT + field

    def index(self, slot: int = 0) -> int:
        """The episode being played in ``slot`` (-1: none)."""
        return int(self.slots[self._at(slot, self.INDEX)])

    def started(self, slot: int = 0) -> float:
        """When the slot's episode began (``time.monotonic``)."""
        return self.slots[self._at(slot, self.STARTED)]

    def steps(self, slot: int = 0) -> int:
        """Steps taken so far in the slot's episode."""
        return int(self.slots[self._at(slot, self.STEPS)])

    def in_flight(self) -> list[tuple[int, int]]:
        """(slot, episode index) of every episode begun and not yet recorded."""
        return [(slot, self.index(slot)) for slot in range(self.batch) if self.index(slot) >= 0]

    @property
    def agent_group(self) -> int:
        """The process group of the worker's agent process (0: none), which the runner kills with the worker."""
        return int(self.slots[self.AGENT_GROUP])

    @agent_group.setter
    def agent_group(self, pgid: int) -> None:
        self.slots[self.AGENT_GROUP] = pgid

    @property
    def acting_since(self) -> float:
        """When the agent call in progress began (0: none in progress)."""
        return self.slots[self.ACTING_SINCE]

    @property
    def call(self) -> str:
        """The agent call in progress (or the last one), as a record's error names it."""
        return self.CALLS[int(self.slots[self.CALL])]

    def begin(self, slot: int, index: int) -> None:
        for field in (self.STEPS, self.PATH, self.COLLISIONS, self.STOPPED):
            self.slots[self._at(slot, field)] = 0.0
        self.slots[self._at(slot, self.DTG)] = float("nan")
        self.slots[self._at(slot, self.STARTED)] = time.monotonic()
        self.slots[self._at(slot, self.INDEX)] = index

    def end(self, slot: int) -> None:
        """The slot's episode is recorded."""
        self.slots[self._at(slot, self.INDEX)] = -1

    @contextmanager
    def acting(self, call: int) -> Iterator[None]:
        """Around an agent call (0 reset, 1 act, 2 trace): the runner times it."""
        self.slots[self.CALL] = call
        self.slots[self.ACTING_SINCE] = time.monotonic()
        try:
            yield
        finally:
            self.slots[self.ACTING_SINCE] = 0.0

    def stepped(self, slot: int, measure: EpisodeMeasure) -> None:
        at = functools.partial(self._at, slot)
        s = self.slots
        s[at(self.PATH)], s[at(self.COLLISIONS)] = measure.path_length, measure.collisions
        s[at(self.DTG)], s[at(self.STOPPED)] = measure.distance_to_goal, float(measure.called_stop)
        s[at(self.STEPS)] = measure.steps

    def measure(self, slot: int, geodesic_distance: float, task: TaskConfig) -> EpisodeMeasure:
        """The slot's episode's measure as far as the worker got."""
        s, at = self.slots, functools.partial(self._at, slot)
        return EpisodeMeasure(
            geodesic_distance=geodesic_distance,
            success_distance=task.success_distance,
            thresholds=task.success_thresholds,
            steps=int(s[at(self.STEPS)]),
            path_length=float(s[at(self.PATH)]),
            collisions=int(s[at(self.COLLISIONS)]),
            called_stop=bool(s[at(self.STOPPED)]),
            distance_to_goal=float(s[at(self.DTG)]),
        )


def _invalid_action(agent_name: str, action_repr: str, step: int) -> str:
    return (
        f"ValueError: agent {agent_name!r} returned invalid action {action_repr} at step {step}; "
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


@dataclasses.dataclass
class _Slot:
    """One of a worker's lockstep episodes: its env and, while an episode runs there, what the player keeps of it."""

    env: SkeNaEnv
    index: int = -1
    """The split episode playing (-1: none)."""
    seed: int = 0
    t0: float = 0.0
    observation: dict[str, Any] | None = None
    frames: list | None = None
    poses: list | None = None


class LockstepPlayer:
    """Split episodes played ``batch`` at a time, in lockstep, by one agent (through ``skena_bench.eval.batching``'s
    calls): every loop begins an episode in each free slot, asks the agent for the actions of every running slot in
    one call, and steps each slot's env. A slot whose episode ends gets the next one; every record is handed to
    ``emit`` as its episode ends, in the order they end.

    A fault stays with its episode where it can be told apart: an error or an invalid action in one slot's reply
    ends that episode; an agent process that dies ends every episode in flight (and a new one is started for the
    rest); an episode past ``--episode-timeout`` is stopped on its own. The records do not depend on ``batch``: an
    episode's seed depends only on its index, and the agent answers each slot as if alone (the batched agents are
    tested for it).
    """

    def __init__(self, make_env: Callable[[], SkeNaEnv], start_agent: Callable[[SkeNaEnv], tuple[Any, AgentInfo]],
                 progress: EpisodeProgress, recorder: Callable | None = None, episode_timeout: float | None = None,
                 batch: int = 1):  # fmt: skip
        self._make_env, self._start_agent = make_env, start_agent
        self.progress, self.recorder, self.episode_timeout = progress, recorder, episode_timeout
        self.batch = batch
        self.slots: list[_Slot] = []
        self.agent: Any = None
        self.info: AgentInfo | None = None

    def play(self, episodes: Iterable[tuple[int, int]], emit: Callable[[EpisodeRecord], bool],
             go_on: Callable[[], bool] = lambda: True) -> None:  # fmt: skip
        """Play ``episodes`` ((index, seed) pairs, begun in this order), handing each record to ``emit``, which says
        whether to go on; stop early when ``go_on()`` is false (nothing in flight is recorded then)."""
        queue = deque(episodes)
        while (queue or self._running()) and go_on():
            if self.agent is None or not self.agent.alive():  # first, or the last one ended its process
                lost = "AgentDied: the agent's process ended between two steps"  # while giving a trace
                if self._running() and not self._fail_running(lost, emit):  # the others lost their agent too
                    return
                self.agent, self.info = self._start_agent(self._env(0))
            starts = {k: self._begin(k, *queue.popleft()) for k in self._free(len(queue))}
            if starts and not self._call(0, self.agent.reset_batch, starts, emit):
                return
            running = {k: self.slots[k].observation for k in self._running()}
            if running and not self._call(1, self.agent.act_batch, running, emit):
                return

    def _env(self, k: int) -> SkeNaEnv:
        while len(self.slots) <= k:
            self.slots.append(_Slot(self._make_env()))
        return self.slots[k].env

    def _free(self, waiting: int) -> list[int]:
        """The free slots to begin the next ``waiting`` episodes in (new slots made up to ``batch``)."""
        free = [k for k, slot in enumerate(self.slots) if slot.index < 0]
        free += range(len(self.slots), self.batch)
        return free[:waiting]

    def _running(self) -> list[int]:
        return [k for k, slot in enumerate(self.slots) if slot.index >= 0]

    def _begin(self, k: int, index: int, seed: int) -> EpisodeStart:
        env = self._env(k)
        slot = self.slots[k]
        slot.index, slot.seed, slot.t0 = index, seed, time.perf_counter()
        self.progress.begin(k, index)
        slot.observation, _ = env.reset(options={"episode_index": index})
        episode = env.episode
        assert episode is not None
        if self.recorder is not None:
            slot.frames, slot.poses = [slot.observation["depth"].copy()], [(*env.position, env.yaw)]
        access = privileged_access(env) if self.info.privileged else None
        return EpisodeStart(episode_id=episode.episode_id, seed=seed, task=env.task, privileged=access)

    def _call(self, call: int, method: Callable, payload: dict[int, Any], emit) -> bool:
        """Ask the agent (reset or act) for the slots of ``payload`` and carry out its replies; whether to go on."""
        try:
            with self.progress.acting(call):
                replies = method(payload)
        except AgentDied as exc:
            return self._fail_running(exc.text, emit, died=True)
        except AgentCallError as exc:  # the request itself failed in the agent's process
            return self._fail_running(exc.text, emit)
        for k, (kind, value) in zip(payload, replies):
            slot = self.slots[k]
            steps = slot.env.measure.steps
            if kind == "error":
                going = self._finish(k, value, emit)
            elif kind == "invalid":
                going = self._finish(k, _invalid_action(self.info.name, value, steps + 1), emit)
            elif call == 0:
                going = True
            else:
                going = self._step(k, int(value), emit)
            if not going:
                return False
        return True

    def _step(self, k: int, action: int, emit) -> bool:
        slot, progress = self.slots[k], self.progress
        obs, _, terminated, truncated, _ = slot.env.step(action)
        progress.stepped(k, slot.env.measure)
        if slot.frames is not None:
            slot.frames.append(obs["depth"].copy())  # copies: the agent may change the arrays it is given
            slot.poses.append((*slot.env.position, slot.env.yaw))
        slot.observation = obs
        if terminated or truncated:
            return self._finish(k, None, emit)
        limit = self.episode_timeout
        if limit and time.monotonic() - progress.started(k) > limit:
            return self._finish(k, f"Timeout: the episode ran past --episode-timeout {limit:g} s (at step "
                                   f"{slot.env.measure.steps}); it was stopped and the run went on", emit)  # fmt: skip
        return True

    def _fail_running(self, text: str, emit, died: bool = False) -> bool:
        """Record every episode in flight as ``text`` (the agent died: with the step it was at); whether to go on."""
        for k in self._running():
            at = f", at step {self.slots[k].env.measure.steps + 1}; the run went on with a new agent process"
            if not self._finish(k, text + at if died else text, emit):
                return False
        return True

    def _finish(self, k: int, error: str | None, emit) -> bool:
        slot = self.slots[k]
        env, index = slot.env, slot.index
        result = env.measure.result(aborted=error is not None)
        record = episode_record(env.episode, index, slot.seed, result, time.perf_counter() - slot.t0, error,
                                shown_sketch_sha256(env))  # fmt: skip
        if self.recorder is not None:
            trace, trace_error = self._trace(k)  # before the slot's next reset clears it
            self.recorder(env, record, slot.frames, poses=slot.poses, trace=trace, trace_error=trace_error)
        slot.index, slot.observation, slot.frames, slot.poses = -1, None, None, None
        going = emit(record)
        self.progress.end(k)
        return going

    def _trace(self, k: int) -> tuple[Any, str | None]:
        """(what the agent's optional trace gives for slot ``k``'s episode, None), or (None, why it failed).

        Called only when the episode is recorded, after its last step and before the slot's next reset, timed like
        any agent call; an agent without ``trace`` gives (None, None). A failing trace never fails the episode:
        its error goes into the trace file instead."""
        if self.agent is None or not self.agent.alive():
            return None, "the agent's process had ended"
        try:
            with self.progress.acting(2):
                return self.agent.trace(k), None
        except AgentCallError as exc:
            return None, exc.text.partition("\n")[0]
        except BaseException as exc:  # noqa: BLE001 - an agent's SystemExit is its error too
            return None, f"{type(exc).__name__}: {exc}"

    def close(self) -> None:
        if self.agent is not None:
            self.agent.close()
        for slot in self.slots:
            slot.env.close()


def privileged_access(env: SkeNaEnv) -> PrivilegedAccess:
    """The ground truth of ``env``'s current episode, for a privileged agent."""
    world = env.world
    return PrivilegedAccess(
        scene=env.scene,
        geodesic=env.geodesic,
        true_pose=lambda: (*env.position, env.yaw),
        can_move=lambda x0, y0, x1, y1: not world.path_collides(x0, y0, x1, y1),
    )


def play_episode(env: SkeNaEnv, agent, info: AgentInfo, index: int, seed: int, recorder: Callable | None = None,
                 progress: EpisodeProgress | None = None) -> EpisodeRecord:  # fmt: skip
    """Play split episode ``index`` with ``agent`` (any agent object, played in this process); its record (the
    agent's errors recorded, not raised), as a worker's ``LockstepPlayer`` would record it.

    With a ``recorder`` it is called after the episode as ``recorder(env, record, depth_frames, poses=...,
    trace=..., trace_error=...)``: ``poses`` are the true world (x, y, yaw) before every agent call and at the end;
    ``trace`` is what the agent's optional ``trace()`` returned and ``trace_error`` why it failed (both None for an
    agent without one).
    """
    player = LockstepPlayer(lambda: env, lambda _: (InProcess(batched(agent, _no_second(info))), info),
                            progress or EpisodeProgress(), recorder)  # fmt: skip
    records: list[EpisodeRecord] = []
    player.play([(index, seed)], lambda record: records.append(record) or True)
    return records[0]


def _no_second(info: AgentInfo) -> Callable[[], Any]:
    def make():
        raise RuntimeError(f"play_episode plays one episode of {info.name!r}, in one slot")

    return make


def play_quota(
    config: EvalConfig, indices: list[int], sidecar: Path, progress: EpisodeProgress, parent: int | None = None
) -> None:
    """Play ``indices`` in this process, ``config.batch`` at a time in lockstep, appending each record to ``sidecar``
    as it ends.

    Stops early when ``parent`` (a pid) is no longer this process's parent, or after an error with
    ``config.fail_fast``. Errors outside an episode (the env or the agent cannot be built) propagate.
    """
    recorder = None
    if config.record:
        from skena_bench.eval.record import EpisodeRecorder

        recorder = EpisodeRecorder(config.record, gif=config.record_gif)
    batch = max(1, min(config.batch or 1, len(indices)))

    def make_env() -> SkeNaEnv:
        env = SkeNaEnv(env_spec=config.env_spec())
        if batch > 1:  # the slots move through the quota's scenes together: each needs its current world only
            env.worlds.limit = 2
        return env

    def emit(record: EpisodeRecord) -> bool:
        append_line(sidecar, record)
        return not (record["error"] and config.fail_fast)  # with --fail-fast the runner stops the run

    player = LockstepPlayer(make_env, lambda env: start_agent(config, env, progress), progress, recorder,
                            config.episode_timeout, batch)  # fmt: skip
    try:
        episodes = [(i, config.seed + i) for i in indices]
        player.play(episodes, emit, go_on=lambda: parent is None or os.getppid() == parent)
    finally:
        player.close()


class InProcess:
    """An agent played in this process (a privileged one in the worker, or one replayed by ``play_episode``), behind
    the batched calls (``batching.batched``); the same surface as an ``AgentProcess``."""

    def __init__(self, player):
        self.reset_batch, self.act_batch, self.trace = player.reset_batch, player.act_batch, player.trace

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
        return InProcess(batched(agent, lambda: make_agent(config.agent, config.checkpoint)[0])), info
    start = EpisodeStart(episode_id="warm-up", seed=0, task=env.task)
    warmup = (start, blank_observation(env.observation_space))
    agent = AgentProcess(config.agent, config.checkpoint, config.init_timeout, warmup=warmup)
    progress.agent_group = agent.pgid
    return agent, dataclasses.replace(agent.info, privileged=False)  # the registry's word, not the agent's


def aborted_record(episode, index: int, seed: int, progress: EpisodeProgress, slot: int, task: TaskConfig,
                   reason: str) -> EpisodeRecord:  # fmt: skip
    """The record of an episode its player could not finish (a dead worker, a timeout): a failure with ``reason``."""
    result = progress.measure(slot, episode.geodesic_distance, task).result(aborted=True)
    return episode_record(episode, index, seed, result, time.monotonic() - progress.started(slot), reason)
