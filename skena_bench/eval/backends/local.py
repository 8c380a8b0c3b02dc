"""The local backend: episodes played in supervised worker processes on this machine."""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
import time
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from skena_bench.config import TaskConfig
from skena_bench.errors import RunError, UserError
from skena_bench.eval.agent_process import blas_threads, describe_exit, die_with_parent, kill_group
from skena_bench.eval.config import EvalConfig
from skena_bench.eval.episodes import EpisodeProgress, aborted_record, play_quota
from skena_bench.eval.schema import record_mismatch
from skena_bench.eval.sidecar import SidecarChanged, SidecarTail, append_line

FATAL_EXIT = 70
"""Exit code of a worker that failed outside any episode (its traceback is on the fatal queue)."""
EPISODE_GRACE = 5.0
"""Seconds past ``--episode-timeout`` after which the runner stops a worker whose player did not stop the episode
itself (it does so between two steps: only an agent call or a step that never ends gets here)."""


def _worker_main(config: EvalConfig, indices: list[int], side: str, slots, fatal, parent: int) -> None:
    """A worker process: play ``indices`` in order, appending each record to the sidecar as it ends."""
    die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the runner, which then stops the workers
    try:
        play_quota(config, indices, Path(side), EpisodeProgress(slots), parent)
    except BaseException as exc:  # noqa: BLE001 - outside an episode nothing may pass silently
        fatal.put(str(exc) if isinstance(exc, UserError) else traceback.format_exc())
        fatal.close()
        fatal.join_thread()
        os._exit(FATAL_EXIT)


@dataclass
class _Worker:
    quota: list[int]
    """Indices this worker still has to play, in order."""
    process: Any = None
    progress: EpisodeProgress | None = None
    """The worker's shared progress slots."""
    deaths_before_an_episode: int = 0
    """Consecutive ends without having started an unfinished episode (a worker that cannot even start)."""


class LocalBackend:
    """Worker processes on this machine (multiprocessing spawn), one per quota, supervised from here.

    Workers append their records to the sidecar themselves and die with this process. One that
    dies or runs past a timeout has each episode it had in flight (``--batch`` of them at most) recorded as an error
    and is replaced by a new worker for the rest of its quota.
    """

    poll = 0.05
    """Seconds between looks at the workers and the sidecar."""

    def run(
        self,
        config: EvalConfig,
        quotas: list[list[int]],
        sidecar: Path,
        episodes: Sequence[Any],
        on_record: Callable[[dict[str, Any]], None],
    ) -> None:
        """Play ``quotas``, one worker process each (the contract of ``skena_bench.eval.backends``)."""
        with closing(self.play(config, quotas, sidecar, episodes)) as records:
            for record in records:
                on_record(record)

    def play(
        self, config: EvalConfig, quotas: list[list[int]], sidecar: Path, episodes: Sequence[Any] | Mapping[int, Any]
    ) -> Iterator[dict[str, Any]]:
        """Play ``quotas`` as ``run`` does, yielding each record once it is in ``sidecar``.

        ``episodes[i]`` is split episode ``i`` (a mapping holding only the quotas' episodes will do). Closing the
        generator early stops the workers.
        """
        self.config, self.side, self.episodes = config, sidecar, episodes
        self.task = TaskConfig()
        ctx = mp.get_context("spawn")
        self._ctx, self._fatal = ctx, ctx.Queue()
        tail = SidecarTail(self.side)
        finished: set[int] = set()
        expected = {i for q in quotas for i in q}
        workers = [self._start(_Worker(q)) for q in quotas if q]

        def collect() -> Iterator[dict[str, Any]]:
            for record in tail.read():
                problem = self._foreign(record, expected, finished)
                if problem:
                    raise SidecarChanged(f"{self.side} got a record this run did not play ({problem})")
                finished.add(record["index"])
                yield record

        try:
            while workers:
                yield from collect()
                for w in list(workers):
                    w.quota = [i for i in w.quota if i not in finished]
                    overdue = self._overdue(w)
                    if overdue is None and w.process.exitcode is None:
                        continue
                    if overdue is not None:
                        w.process.kill()
                    w.process.join()
                    kill_group(w.progress.agent_group)  # its agent's process, and anything the agent forked
                    yield from collect()  # what it finished just before it ended
                    w.quota = [i for i in w.quota if i not in finished]
                    if w.process.exitcode == FATAL_EXIT:
                        raise RunError(f"a worker failed outside an episode: {self._fatal_message()}")
                    if w.quota:
                        self._abort_current(w, overdue or self._died(w))
                    if w.quota:
                        self._start(w)
                    else:
                        workers.remove(w)
                time.sleep(self.poll)
            yield from collect()  # the records this process wrote for the last workers' aborted episodes
        finally:
            for w in workers:
                if w.process.is_alive():
                    w.process.kill()
                w.process.join()
                kill_group(w.progress.agent_group)

    def _foreign(self, record: dict[str, Any], expected: set[int], finished: set[int]) -> str | None:
        """Why ``record`` cannot be one of this run's (another's index, a repeat, another episode); None if it is."""
        index = record.get("index")
        if index not in expected or isinstance(index, bool):
            return f"index {index!r} is not one of the episodes this run plays"
        if index in finished:
            return f"episode index {index} is recorded twice"
        return record_mismatch(record, self.episodes[index], index, self.config.seed + index)

    def _start(self, w: _Worker) -> _Worker:
        batch = max(1, min(self.config.batch or 1, len(w.quota)))
        slots = EpisodeProgress.clear(self._ctx.Array("d", EpisodeProgress.size(batch), lock=False), batch)
        w.progress = EpisodeProgress(slots, batch)
        w.process = self._ctx.Process(
            target=_worker_main,
            args=(self.config, list(w.quota), str(self.side), slots, self._fatal, os.getpid()),
            daemon=False,  # it starts the agent's process; it dies with this one anyway (PR_SET_PDEATHSIG, play)
        )
        with blas_threads(1):
            w.process.start()
        return w

    def _overdue(self, w: _Worker) -> dict[int, str] | None:
        """Why the worker is out of time, as the reason for each of its episodes in flight; None if it is not.

        An agent call past ``--step-timeout`` stops the worker and every episode in flight with it. An episode past
        ``--episode-timeout`` is stopped by the worker itself between two steps; the worker is stopped here only
        when it does not (an agent call or a step that never ends), ``EPISODE_GRACE`` seconds later."""
        p, now = w.progress, time.monotonic()
        flying = p.in_flight()
        if not flying or w.process.exitcode is not None:
            return None
        step, episode = self.config.step_timeout, self.config.episode_timeout
        acting = p.acting_since
        if step and acting and now - acting > step:  # None or 0: no limit
            call = p.call if p.batch == 1 or p.call == "trace()" else p.call.replace("()", "_batch()")
            what = f"{call} call" if p.batch == 1 else f"{call} call over {len(flying)} episodes,"
            return {
                slot: f"Timeout: the agent's {what} at step {p.steps(slot) + 1} ran past --step-timeout {step:g} s; "
                "the worker was stopped and the run went on"
                for slot, _ in flying
            }
        late = [slot for slot, _ in flying if episode and now - p.started(slot) > episode + EPISODE_GRACE]
        if not late:
            return None
        return {
            slot: f"Timeout: the episode ran past --episode-timeout {episode:g} s (at step {p.steps(slot)}); the "
            "worker was stopped and the run went on"
            if slot in late
            else f"Timeout: stopped with its worker, which another episode kept past --episode-timeout {episode:g} s "
            f"(at step {p.steps(slot)}); the run went on"
            for slot, _ in flying
        }

    def _died(self, w: _Worker) -> dict[int, str]:
        p = w.progress
        return {
            slot: f"WorkerDied: the worker process {describe_exit(w.process.exitcode)} while playing this episode "
            f"(at step {p.steps(slot) + 1}); the agent or a library it calls ended the process "
            "(os._exit, a crash, a signal). The run went on with a new worker"
            for slot, _ in p.in_flight()
        }

    def _abort_current(self, w: _Worker, reasons: dict[int, str]) -> None:
        """Record the episodes the worker was playing as errors (``reasons``: slot -> why) and drop them from its
        quota.

        A worker that ended between episodes (none of its unfinished ones begun) is only restarted,
        a few times, so a worker that cannot even start stops the run instead of looping.
        """
        p = w.progress
        flying = [(slot, index) for slot, index in p.in_flight() if index in w.quota]
        if not flying:
            w.deaths_before_an_episode += 1
            if w.deaths_before_an_episode >= 3:
                raise RunError(
                    f"a worker process {describe_exit(w.process.exitcode)} three times in a row before playing an "
                    "episode (its error output is above); nothing was recorded for its episodes"
                )
            return
        w.deaths_before_an_episode = 0
        for slot, index in flying:
            seed = self.config.seed + index
            record = aborted_record(self.episodes[index], index, seed, p, slot, self.task, reasons[slot])
            append_line(self.side, record)
            w.quota.remove(index)

    def _fatal_message(self) -> str:
        try:
            return self._fatal.get(timeout=5.0)
        except queue.Empty:
            return "(the worker left no message)"
