"""An agent in a process of its own: observations go in, actions come out, nothing else crosses.

The runner never lets an unprivileged agent share a process with the env. ``AgentProcess`` starts the agent's
process (multiprocessing spawn, so it inherits no memory of its parent), imports and builds the agent there and
warms it up, all under one timeout (``--init-timeout``); then every ``reset_batch``, ``act_batch`` and ``trace`` is
a message over a pipe, for the K episodes (slots) the worker plays in lockstep (an agent that is not batched is
played one instance per slot: ``skena_bench.eval.batching``). What the agent can reach is what was sent: the
``EpisodeStart`` (episode id, seed, task config) and the observation's arrays. An exception in the agent comes
back as its text, per slot; an agent that ends its process is noticed at once (``AgentDied``), as is one that
never answers (the runner's step timeout).

The agent's process leads a process group of its own and dies with its parent (Linux), and ``close`` kills the
whole group, so whatever the agent forked ends with it.

Warm-up: before the first episode the agent gets one ``reset`` (episode id ``warm-up``) and one ``act`` on a
blank observation (the task's spaces at their lowest values), so imports, compilation (numba, torch) and lazy
loading are timed as start-up, not charged to the first step; an exception there is ignored (the real episodes
record it if it is real), and every episode starts with its own ``reset``. An agent can define
``warmup(start, observation)`` to do its own (its exceptions stop the run), or set ``warmup = False`` to have
none (an agent whose ``act`` has effects outside itself, such as the human player).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
import time
import traceback
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from typing import Any

import numpy as np
from gymnasium import spaces

from skena_bench.agents import AgentInfo, EpisodeStart, make_agent
from skena_bench.config import TASK_VERSIONS
from skena_bench.errors import RunError, UserError
from skena_bench.eval.batching import Reply, batched, declared_batch, error_text

POLL = 0.05
"""Seconds between looks at whether the agent's process is still alive while waiting for its answer."""
CONSTANT_KEYS = ("sketch", "sketch_start", "sketch_goal", "sketch_heading")
"""Observation keys whose arrays the env keeps through an episode: sent at the first step only."""
SAME = "__sent_once__"
"""Key of an ``act`` message holding the constant arrays, when they are (re)sent."""


class AgentInitError(RunError):
    """The agent could not be imported, built or warmed up in its process."""


class AgentCallError(Exception):
    """The agent raised in ``reset``, ``act`` or ``trace``; ``text`` is its exception and traceback."""

    def __init__(self, text: str):
        super().__init__(text)
        self.text = text


class AgentDied(AgentCallError):
    """The agent's process ended while it was being asked for something."""


def describe_exit(code: int | None) -> str:
    """``exited with code 1`` / ``was killed by signal SIGKILL``."""
    if code is not None and code < 0:
        try:
            return f"was killed by signal {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with code {code}"


def die_with_parent(parent: int) -> None:
    """Ask the kernel to kill this process when ``parent`` dies (Linux); exit now if it already has."""
    if sys.platform.startswith("linux"):
        import ctypes

        with suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # 1 = PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(0)


def kill_group(pgid: int) -> None:
    """SIGKILL every process left in group ``pgid`` (none left, or not ours: nothing)."""
    if pgid > 0:
        with suppress(ProcessLookupError, PermissionError):
            os.killpg(pgid, signal.SIGKILL)


def blank_observation(space: spaces.Dict) -> dict[str, np.ndarray]:
    """An observation of ``space`` with every value at its lowest (zero where zero is allowed)."""
    return {key: np.clip(np.zeros(box.shape), box.low, box.high).astype(box.dtype) for key, box in space.items()}


BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""Variables that size numpy's BLAS thread pool, set to 1 for the agent's process where the user set none."""


@contextmanager
def blas_threads(n: int) -> Iterator[None]:
    """Processes started in the block get a BLAS pool of ``n`` threads unless the user sized it (the runner's
    workers and agent processes: one core per process is the runner's rule, ``--workers``). Measured with
    benchmarks/bench_agent_boundary.py: OpenBLAS's idle threads spin after each call and took the other process's
    core, which made SkeNavigator's steps 17-23 % slower with the agent in its own process."""
    before = {name: os.environ.get(name) for name in BLAS_THREADS}
    for name, value in before.items():
        if value is None:
            os.environ[name] = str(n)
    try:
        yield
    finally:
        for name, value in before.items():
            if value is None:
                os.environ.pop(name, None)


def _same_array(a: Any, b: Any) -> bool:
    """Whether ``a`` (what was sent) holds what ``b`` does: the same object, or equal shape, dtype and values."""
    if a is b:
        return True
    return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.shape == b.shape and a.dtype == b.dtype
            and np.array_equal(a, b))  # fmt: skip


def _one_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _warm_up(agent: Any, player: Any, warmup: tuple[EpisodeStart, dict[str, np.ndarray]] | None) -> None:
    own = getattr(agent, "warmup", None)
    if warmup is None or own is False:
        return
    start, observation = warmup
    if callable(own):
        own(start, observation)
        return
    # errors come back as replies and are dropped: a blank observation may mean nothing to it; the episodes will tell
    player.reset_batch({0: start})
    player.act_batch({0: observation})


def _answer(player: Any, kind: str, payload: Any) -> tuple[str, Any]:
    if kind == "reset_batch":
        return "ok", player.reset_batch(payload)
    if kind == "act_batch":
        return "ok", player.act_batch(payload)
    if kind == "trace":
        return "ok", player.trace(payload)
    raise ValueError(f"unknown request {kind!r}")


def _agent_main(conn, spec: str, checkpoint: str | None, parent: int, warmup) -> None:
    """The agent's process: build the agent, say so, then answer requests until told to close."""
    os.setpgrp()  # a group of its own, so close() ends whatever the agent forks
    die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the runner, which then ends this process
    try:
        agent, info = make_agent(spec, checkpoint)
        player = batched(agent, lambda: make_agent(spec, checkpoint)[0])
        wants = {
            "resolution": getattr(agent, "resolution", None),
            "sketch_size": getattr(agent, "sketch_size", None),
            "rgb": bool(getattr(agent, "rgb", False)),
            "batch_size": declared_batch(agent),
            "task_versions": [str(v) for v in getattr(agent, "task_versions", TASK_VERSIONS)],
        }
        _warm_up(agent, player, warmup)
        conn.send(("ready", (info, wants)))
    except BaseException as exc:  # noqa: BLE001 - an agent's SystemExit or KeyboardInterrupt is its error too
        user = isinstance(exc, UserError)
        conn.send(("error", str(exc) if user else f"{_one_line(exc)} (at {_where(exc)})"))
        return
    constant: dict[int, dict[str, Any]] = {}  # per slot, the arrays that stay the same through its episode
    while True:
        try:
            kind, payload = conn.recv()
        except (EOFError, OSError):
            return
        if kind == "close":
            return
        if kind == "act_batch":  # the arrays that stay the same through an episode are sent once, at its first step
            for slot, observation in payload.items():
                if SAME in observation:
                    constant[slot] = {**constant.get(slot, {}), **observation.pop(SAME)}
                payload[slot] = {**observation, **constant.get(slot, {})}
        elif kind == "reset_batch":
            for slot in payload:
                constant.pop(slot, None)
        try:
            reply = _answer(player, kind, payload)
        except BaseException as exc:  # noqa: BLE001 - as above
            reply = ("error", error_text(exc))
        try:
            conn.send(reply)
        except Exception as exc:  # an answer that cannot cross the pipe (unpicklable trace, say)
            conn.send(("error", f"{kind}() returned something that cannot be sent back: {_one_line(exc)}"))


def _where(exc: BaseException) -> str:
    """``file:line`` of the innermost frame of ``exc``."""
    tb = traceback.extract_tb(exc.__traceback__)
    return f"{tb[-1].filename}:{tb[-1].lineno}" if tb else "unknown"


class AgentProcess:
    """An agent played in a process of its own, through the batched calls of ``skena_bench.eval.batching``.

    ``warmup`` is the (start, observation) of the warm-up (None: none, as when only the agent's description is
    wanted). ``init_timeout`` bounds import, construction and warm-up together (None or 0: no limit).
    """

    def __init__(
        self,
        spec: str,
        checkpoint: str | None = None,
        init_timeout: float | None = 120.0,
        warmup: tuple[EpisodeStart, dict[str, np.ndarray]] | None = None,
    ):
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self.spec = spec
        self.process = ctx.Process(
            target=_agent_main, args=(child, spec, checkpoint, os.getpid(), warmup), daemon=True, name="agent"
        )
        with blas_threads(1):
            self.process.start()
        child.close()
        self._sent: dict[int, dict[str, Any]] = {}
        try:
            kind, payload = self._receive(init_timeout, "being created")
        except AgentDied as exc:
            raise AgentInitError(str(exc)) from None
        except TimeoutError:
            self.close()
            raise AgentInitError(
                f"agent {spec!r} took longer than --init-timeout {init_timeout:g} s to import, build and warm up; "
                "raise --init-timeout if it is only slow"
            ) from None
        if kind != "ready":
            self.close()
            raise AgentInitError(f"agent {spec!r} failed while being created: {payload}")
        info, self.wants = payload
        self.info: AgentInfo = info

    @property
    def pgid(self) -> int:
        """The agent's process group (its pid)."""
        return self.process.pid or 0

    def alive(self) -> bool:
        return self.process.is_alive()

    def _receive(self, timeout: float | None, doing: str) -> tuple[str, Any]:
        deadline = time.monotonic() + timeout if timeout else None
        while not self._conn.poll(POLL):
            if not self.process.is_alive() and not self._conn.poll(0):
                self.process.join()
                self.close()
                raise AgentDied(
                    f"AgentDied: the agent's process {describe_exit(self.process.exitcode)} while {doing}; the agent "
                    "or a library it calls ended it (os._exit, a crash, a signal)"
                )
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError
        try:
            return self._conn.recv()
        except (EOFError, OSError):
            self.process.join(timeout=5)
            self.close()
            raise AgentDied(
                f"AgentDied: the agent's process {describe_exit(self.process.exitcode)} while {doing}"
            ) from None

    def _call(self, kind: str, payload: Any, doing: str) -> Any:
        try:
            self._conn.send((kind, payload))
        except (BrokenPipeError, OSError):
            self._receive(None, doing)  # raises AgentDied
        reply, value = self._receive(None, doing)
        if reply == "error":
            raise AgentCallError(value)
        return value

    def reset_batch(self, starts: dict[int, EpisodeStart]) -> list[Reply]:
        """Episodes begin in the slots of ``starts``; a reply per slot (``skena_bench.eval.batching``)."""
        for slot in starts:  # arrays of the slot's last episode may be freed and their ids reused
            self._sent.pop(slot, None)
        return self._call("reset_batch", starts, "in reset()")

    def act_batch(self, observations: dict[int, dict[str, Any]]) -> list[Reply]:
        """A reply per slot (an action, or why there is none) for ``observations``. The sketch and its markers stay
        the same through an episode (the env hands a fresh copy at every step, as gymnasium asks): they cross the
        pipe at its first step, and again only if their content changes (comparing costs microseconds; sending the
        sketch at every step cost a third of SkeNavigator's step in 16 slots, benchmarks/bench_agent_boundary.py)."""
        messages = {}
        for slot, observation in observations.items():
            message, constant, sent = dict(observation), {}, self._sent.setdefault(slot, {})
            for key in CONSTANT_KEYS:
                if key in message:
                    value = message.pop(key)
                    if not _same_array(sent.get(key), value):
                        constant[key] = value
            if constant:
                message[SAME] = constant
                sent.update({key: np.array(value, copy=True) for key, value in constant.items()})  # as sent
            messages[slot] = message
        return self._call("act_batch", messages, "in act()")

    def trace(self, slot: int = 0) -> Any:
        """What the agent's optional ``trace`` gives for the episode that just ended in ``slot``."""
        return self._call("trace", slot, "in trace()")

    def close(self) -> None:
        """End the agent's process and everything it started."""
        if self.process.is_alive():
            with suppress(OSError):
                self._conn.send(("close", None))
            self.process.join(timeout=2)
        kill_group(self.pgid)
        self.process.join(timeout=5)
        self._conn.close()
