"""Any agent as a batched one: the runner plays K episodes at once in lockstep, each in a numbered slot.

An agent may implement the batched protocol itself (``reset_batch`` / ``act_batch``, see ``skena_bench.agents``);
one that has only ``reset`` / ``act`` is played as ``SlotAgents``: one instance of it per slot, each asked in turn,
so a plugin written for one episode at a time keeps working under any ``--batch``. Both answer through ``Batched``,
whose replies are per slot, so that a fault stays with the episode it belongs to wherever it can be told apart: an
exception in one slot's ``act`` of a ``SlotAgents`` fails that episode only; an exception in a native
``act_batch`` fails every episode in the batch (nothing tells which one was at fault); an invalid action fails
the episode it was returned for.

A reply per slot is ``("ok", value)``, ``("invalid", repr of what came back)`` or ``("error", text)``.
"""

from __future__ import annotations

import traceback
from collections.abc import Callable, Mapping
from typing import Any

from skena_bench.core import as_action

Reply = tuple[str, Any]


def is_batched(agent: Any) -> bool:
    """Whether ``agent`` implements the batched protocol itself (both ``reset_batch`` and ``act_batch``)."""
    return callable(getattr(agent, "reset_batch", None)) and callable(getattr(agent, "act_batch", None))


def declared_batch(agent: Any) -> int:
    """The batch the agent declares (its ``batch_size`` attribute; 1 for an agent that is not batched)."""
    size = getattr(agent, "batch_size", None) if is_batched(agent) else None
    return size if isinstance(size, int) and not isinstance(size, bool) and size >= 1 else 1


def error_text(exc: BaseException) -> str:
    """An agent's exception as a record's error: its type, message and the last frames of its traceback."""
    return f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=4)}"


def _action_reply(action: Any) -> Reply:
    value = as_action(action)
    return ("ok", value) if value is not None else ("invalid", repr(action)[:200])


class SlotAgents:
    """An agent with only ``reset`` / ``act``, one instance per slot (made when the slot is first used)."""

    def __init__(self, first: Any, make: Callable[[], Any]):
        self._agents = {0: first}
        self._make = make

    def agent(self, slot: int) -> Any:
        """The slot's instance (the first one serves slot 0, and any slot while there is one)."""
        if slot not in self._agents:
            self._agents[slot] = self._make()
        return self._agents[slot]

    def reset_batch(self, starts: Mapping[int, Any]) -> list[Reply]:
        replies = []
        for slot, start in starts.items():
            try:
                self.agent(slot).reset(start)
                replies.append(("ok", None))
            except BaseException as exc:  # noqa: BLE001 - an agent's SystemExit is its episode's error too
                replies.append(("error", error_text(exc)))
        return replies

    def act_batch(self, observations: Mapping[int, Any]) -> list[Reply]:
        replies = []
        for slot, observation in observations.items():
            try:
                replies.append(_action_reply(self.agent(slot).act(observation)))
            except BaseException as exc:  # noqa: BLE001 - as above
                replies.append(("error", error_text(exc)))
        return replies

    def trace(self, slot: int) -> Any:
        trace = getattr(self.agent(slot), "trace", None)
        return trace() if callable(trace) else None


class NativeBatch:
    """An agent that implements ``reset_batch`` / ``act_batch`` itself; its exceptions fail the whole batch."""

    def __init__(self, agent: Any):
        self.agent = agent

    def reset_batch(self, starts: Mapping[int, Any]) -> list[Reply]:
        try:
            self.agent.reset_batch(dict(starts))
        except BaseException as exc:  # noqa: BLE001 - as above
            return [("error", error_text(exc))] * len(starts)
        return [("ok", None)] * len(starts)

    def act_batch(self, observations: Mapping[int, Any]) -> list[Reply]:
        try:
            actions = self.agent.act_batch(dict(observations))
        except BaseException as exc:  # noqa: BLE001 - as above
            return [("error", error_text(exc))] * len(observations)
        try:  # a list, a tuple, an array or any iterable of actions; a string is not one
            actions = None if isinstance(actions, (str, bytes)) else list(actions)
        except TypeError:
            actions = None
        if actions is None or len(actions) != len(observations):
            got = "no sequence" if actions is None else f"{len(actions)} actions"
            text = f"ValueError: act_batch returned {got} for {len(observations)} observations; return one per slot"
            return [("error", text)] * len(observations)
        return [_action_reply(a) for a in actions]

    def trace(self, slot: int) -> Any:
        trace = getattr(self.agent, "trace", None)
        return trace(slot) if callable(trace) else None


def batched(agent: Any, make: Callable[[], Any]) -> SlotAgents | NativeBatch:
    """``agent`` behind the per-slot replies: itself where it is batched, else one instance per slot (``make``
    builds another)."""
    return NativeBatch(agent) if is_batched(agent) else SlotAgents(agent, make)
