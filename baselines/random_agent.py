"""Random: uniform over the four actions, seeded per episode (as in the paper).

It plays episodes batched too (``reset_batch`` / ``act_batch``, see ``skena_bench.agents``): one generator per slot,
seeded by the slot's episode, so an episode's actions are the same alone or in any batch.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from skena_bench.agents import EpisodeStart


class RandomAgent:
    """Picks STOP, MOVE_FORWARD, TURN_LEFT or TURN_RIGHT uniformly; each slot's generator is reseeded every episode."""

    name = "random"
    version = "1"
    privileged = False
    batch_size = 1
    """Episodes it asks to play at once: one, as its step costs nothing that batching would share (it plays any
    ``--batch``)."""

    def __init__(self) -> None:
        self._rngs: dict[int, np.random.Generator] = {}

    def reset(self, start: EpisodeStart) -> None:
        self.reset_batch({0: start})

    def act(self, observation: dict[str, Any]) -> int:
        return self.act_batch({0: observation})[0]

    def reset_batch(self, starts: dict[int, EpisodeStart]) -> None:
        for slot, start in starts.items():
            self._rngs[slot] = np.random.default_rng(start.seed)

    def act_batch(self, observations: dict[int, dict[str, Any]]) -> list[int]:
        return [int(self._rngs[slot].integers(4)) for slot in observations]
