"""The agent protocol and the registry that finds agents by name.

An agent is any object with ``reset(start)`` and ``act(observation) -> int``. The runner plays it in a
process of its own (``skena_bench.eval.agent_process``), so it receives the observation and the ``EpisodeStart``
below and nothing else: no env, no episode, no scene. Privileged access (the true pose and map) is granted by
name, in ``PRIVILEGED_AGENTS``, to agents the maintainers mark; an agent's own ``privileged`` attribute grants
nothing.
Agents are found by name among the entry points of the group ``skena_bench.agents``
(skena-bench's own baselines register there exactly as a user's package would), or
given as ``package.module:Class`` or ``path/to/file.py:Class``. Nothing is imported
until an agent is looked up.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import sys
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points, packages_distributions, version
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from skena_bench.config import TaskConfig
from skena_bench.core import sha256_file
from skena_bench.errors import UserError, did_you_mean

ENTRY_POINT_GROUP = "skena_bench.agents"
BUILTIN_DISTRIBUTION = "skena-bench"
"""The distribution whose entry points are skena-bench's own agents."""
PRIVILEGED_AGENTS = frozenset({"oracle"})
"""Registered names of the agents granted privileged access, when skena-bench itself registers them. The only
way to privilege: an attribute on the agent grants nothing, and a maintainer adds a name here."""


@dataclass(frozen=True)
class PrivilegedAccess:
    """Ground truth beyond odometry, handed only to the agents of ``PRIVILEGED_AGENTS``."""

    scene: Any
    """The ``Scene`` (true geometry and rooms)."""
    geodesic: Any
    """The ``GeodesicField`` toward the goal."""
    true_pose: Callable[[], tuple[float, float, float]]
    """Current (x, y, yaw) in the world frame."""
    can_move: Callable[[float, float, float, float], bool]
    """``can_move(x0, y0, x1, y1)``: whether the body can move straight from one point to the other."""


@dataclass(frozen=True)
class EpisodeStart:
    """What an agent learns when an episode starts."""

    episode_id: str
    """The episode's id (nothing else of the episode: its start, goal and scene are not the agent's to see)."""
    seed: int
    """Seed for the agent's own generator in this episode (independent of worker assignment)."""
    task: TaskConfig
    """The task's parameters (step, turn, limits, sensors)."""
    privileged: PrivilegedAccess | None = None
    """Ground truth, for the agents of ``PRIVILEGED_AGENTS``; None otherwise."""


@runtime_checkable
class Agent(Protocol):
    """What the runner calls. ``name``, ``version``, ``checkpoint``, ``resolution``, ``sketch_size`` and ``rgb`` are
    optional attributes; so is ``warmup`` (see ``skena_bench.eval.agent_process``). A ``privileged`` attribute
    is ignored: privilege is granted by ``PRIVILEGED_AGENTS``.

    Also optional, a method ``trace() -> dict[str, list]`` for recordings: with ``skena-bench eval --record DIR``
    the runner calls it once after each episode (in the agent's process, after the last ``act`` and before the
    next ``reset``, under the same step timeout) and writes ``DIR/<episode>.json`` with the walked path, the true goal
    and the trace. The dict holds one list per key with one entry per ``act()`` call of the episode: under
    ``"goal"`` the agent's predicted goal as ``(x forward, y left)`` in metres in the episode's start frame (the
    frame of ``observation["pose"]``), or None where it has none, which the picture draws on the layout
    coloured by step; any other key holds free-form per-step numbers, stored as given. Returning None records
    no trace; an exception in ``trace()`` is noted in the file and never fails the episode. Without ``--record``
    it is never called. See ``skena_bench.eval.record``.
    """

    def reset(self, start: EpisodeStart) -> None:
        """Called once at the start of every episode."""

    def act(self, observation: dict[str, Any]) -> int:
        """The next action: 0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT."""


class BatchedAgent(Agent, Protocol):
    """An agent that plays K episodes at once (``skena-bench eval --batch K``): optional, for agents whose cost is
    per call (a network run over a batch costs little more than over one observation).

    Each worker plays K episodes in lockstep, in numbered slots 0..K-1; when one ends, its slot gets the next
    episode of the worker's quota. ``batch_size`` (optional) is the K the agent declares, the run's default.
    ``trace(slot)`` replaces ``trace()`` (see ``Agent``). The records must not depend on K: answer each slot as if it
    were alone (its own generator, seeded by its ``EpisodeStart``). An agent with only ``reset`` / ``act`` is played
    one instance per slot, so ``--batch`` works for it too (``skena_bench.eval.batching``). An exception in
    ``act_batch`` fails every episode in the batch; an invalid action fails its own episode.
    """

    batch_size: int

    def reset_batch(self, starts: dict[int, EpisodeStart]) -> None:
        """Episodes begin in the slots of ``starts``; every other slot keeps its episode."""

    def act_batch(self, observations: dict[int, dict[str, Any]]) -> list[int]:
        """One action per entry of ``observations`` (slot -> observation, the running slots only), in its order."""


IDENTITY_FIELDS = ("name", "version", "checkpoint_sha256")
"""What an agent is, as the keys of a results file's agent block: its name, the version it declares and the sha256 of
its weights (with the task version and the dataset hash, the leaderboard's row). An agent whose behaviour changes
declares a new version; a change that keeps behaviour (a comment, a refactor) keeps the row. The behavioural test
(``tests/test_behaviour.py``) replays committed episodes of every shipped agent to hold the shipped ones to that."""
PROVENANCE_FIELDS = ("spec", "distribution", "distribution_version", "source_sha256")
"""Where the agent's code came from, as the runner measured it: recorded in every results file and shown in the
leaderboard's details, but not identity (with ``environment.git_commit``, which the runner records beside them)."""


@dataclass(frozen=True)
class AgentInfo:
    """How an agent describes itself in a results file: what it says, and what the runner measured.

    ``identity()`` is what the leaderboard keys a row by (``IDENTITY_FIELDS``); ``code_identity()`` is the stricter
    key a resumed run must share with the run it continues (the code's provenance too, so an edited agent file
    never mixes into a half-finished run).
    """

    name: str
    """Display name (the agent's ``name`` attribute)."""
    spec: str
    """How it was looked up: registered name, ``module:Class`` or ``file.py:Class``."""
    version: str
    """The agent's ``version`` attribute ("unversioned" without one): part of its identity, so an agent whose
    behaviour changes declares a new one."""
    privileged: bool
    """Whether the registry grants it ground truth beyond depth, sketch and odometry (``is_privileged``)."""
    checkpoint: str | None
    """Checkpoint path, if any."""
    checkpoint_sha256: str | None
    """sha256 of the checkpoint file."""
    distribution: str | None = None
    """The installed distribution that provides the agent's code (None for a loose file)."""
    distribution_version: str | None = None
    """That distribution's version."""
    source_sha256: str | None = None
    """sha256 of the source file that defines the agent class (provenance: a comment changes it)."""

    def identity(self) -> dict[str, str | None]:
        """What the agent is (``IDENTITY_FIELDS``): name, declared version and checkpoint sha256."""
        return {key: getattr(self, key) for key in IDENTITY_FIELDS}

    def provenance(self) -> dict[str, str | None]:
        """Where its code came from (``PROVENANCE_FIELDS``): recorded, shown, not identity."""
        return {key: getattr(self, key) for key in PROVENANCE_FIELDS}

    def code_identity(self) -> dict[str, str | None]:
        """What a resumed run must share with the run it continues: the code (its provenance, source sha256
        included, so any edit of the agent's file is refused) and the weights."""
        return {
            "spec": self.spec,
            "distribution": self.distribution,
            "distribution_version": self.distribution_version,
            "source_sha256": self.source_sha256,
            "checkpoint_sha256": self.checkpoint_sha256,
        }


class AgentNotFound(UserError, ValueError):
    """No agent matches the name or path."""


class CheckpointNotFound(UserError, FileNotFoundError):
    """The checkpoint given to an agent is not a file."""


class NotAnAgent(UserError, TypeError):
    """The object found for a name lacks ``reset`` and ``act``."""


def _entry_points() -> dict[str, list[Any]]:
    found: dict[str, list[Any]] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        found.setdefault(ep.name, []).append(ep)
    return found


def registered_agents() -> dict[str, str]:
    """Registered agent names and their ``module:Class`` targets (nothing imported); duplicates are an error."""
    out = {}
    for name, eps in sorted(_entry_points().items()):
        if len({ep.value for ep in eps}) > 1:
            where = "; ".join(f"{ep.value} (from {ep.dist.name if ep.dist else '?'})" for ep in eps)
            raise ValueError(f"agent name {name!r} is registered more than once: {where}. Rename one of them.")
        out[name] = eps[0].value
    return out


def _is_builtin(eps: list[Any]) -> bool:
    return any(ep.dist is not None and ep.dist.name == BUILTIN_DISTRIBUTION for ep in eps)


def builtin_agents() -> dict[str, bool]:
    """The agents skena-bench itself registers, by name, with whether they are privileged (nothing imported).

    A results file that claims one of these names must be that agent: the leaderboard checks it.
    """
    return {name: name in PRIVILEGED_AGENTS for name, eps in _entry_points().items() if _is_builtin(eps)}


def is_privileged(spec: str) -> bool:
    """Whether the agent looked up as ``spec`` gets privileged access: a name of ``PRIVILEGED_AGENTS`` that
    skena-bench itself registers (never a ``module:Class`` or file spec, never by the agent's own say)."""
    return spec in PRIVILEGED_AGENTS and _is_builtin(_entry_points().get(spec, []))


def _load_target(target: str) -> type:
    module_name, _, attr = target.partition(":")
    if not attr:
        raise AgentNotFound(f"{target!r} is not of the form package.module:Class")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # a user's module can fail in any way; say which and why in one line
        raise AgentNotFound(f"cannot import {module_name!r} for agent {target!r}: {type(exc).__name__}: {exc}") from exc
    try:
        return getattr(module, attr)
    except AttributeError as exc:
        raise AgentNotFound(f"module {module_name!r} has no {attr!r}") from exc


def _load_file(spec: str) -> type:
    path_text, _, attr = spec.rpartition(":")
    path = Path(path_text)
    if not path.is_file():
        raise AgentNotFound(f"no such agent file {path}")
    module_name = f"skena_user_agent_{hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:12]}"
    module_spec = importlib.util.spec_from_file_location(module_name, path)
    assert module_spec is not None and module_spec.loader is not None
    module = importlib.util.module_from_spec(module_spec)
    sys.modules[module_name] = module
    try:
        module_spec.loader.exec_module(module)
    except SyntaxError as exc:
        sys.modules.pop(module_name, None)
        raise AgentNotFound(f"{path}:{exc.lineno}: syntax error in the agent file: {exc.msg}") from exc
    except Exception as exc:
        sys.modules.pop(module_name, None)
        raise AgentNotFound(f"{path} failed to import: {type(exc).__name__}: {exc}") from exc
    if not hasattr(module, attr):
        raise AgentNotFound(f"{path} defines no {attr!r}")
    return getattr(module, attr)


def load_agent_class(spec: str) -> type:
    """The agent class for a registered name, ``package.module:Class`` or ``path/to/file.py:Class``."""
    if ":" in spec:
        path_part = spec.rpartition(":")[0]
        return _load_file(spec) if path_part.endswith(".py") else _load_target(spec)
    agents = registered_agents()
    if spec not in agents:
        hint = did_you_mean(spec, agents, n=3)
        raise AgentNotFound(
            f"unknown agent {spec!r}.{hint} Registered agents: {', '.join(agents) or 'none'}. "
            "You can also pass package.module:Class or path/to/file.py:Class."
        )
    return _load_target(agents[spec])


def _provenance(spec: str, cls: type) -> tuple[str | None, str | None, str | None]:
    """(distribution, its version, sha256 of the defining source file) of an agent class.

    A registered name's distribution is the one that registered it; for ``module:Class`` it is the
    distribution that installed the top-level package (None for a loose file or an uninstalled module).
    """
    try:
        source = inspect.getsourcefile(cls)
    except TypeError:
        source = None
    digest = sha256_file(Path(source)) if source and Path(source).is_file() else None
    registered = _entry_points().get(spec, []) if ":" not in spec else []
    dists = sorted({ep.dist.name for ep in registered if ep.dist is not None})
    if not dists:
        dists = sorted(set(packages_distributions().get(cls.__module__.partition(".")[0]) or ()))
    if len(dists) != 1:
        return None, None, digest
    return dists[0], version(dists[0]), digest


def make_agent(spec: str, checkpoint: str | None = None) -> tuple[Agent, AgentInfo]:
    """An agent instance for ``spec`` (given ``checkpoint=`` when one is passed) and its description."""
    cls = load_agent_class(spec)
    if checkpoint is not None and not Path(checkpoint).is_file():
        raise CheckpointNotFound(f"checkpoint {checkpoint} does not exist; give the path of a checkpoint file")
    agent = cls(checkpoint=checkpoint) if checkpoint is not None else cls()
    if not isinstance(agent, Agent):
        raise NotAnAgent(f"{spec} is not an agent: it needs reset(start) and act(observation) methods")
    ckpt = checkpoint or getattr(agent, "checkpoint", None)
    distribution, distribution_version, source_sha256 = _provenance(spec, cls)
    info = AgentInfo(
        name=str(getattr(agent, "name", spec.rpartition(":")[2] or spec)),
        spec=spec,
        version=str(getattr(agent, "version", "unversioned")),
        privileged=is_privileged(spec),
        checkpoint=str(ckpt) if ckpt else None,
        checkpoint_sha256=sha256_file(Path(ckpt)) if ckpt and Path(ckpt).is_file() else None,
        distribution=distribution,
        distribution_version=distribution_version,
        source_sha256=source_sha256,
    )
    return agent, info
