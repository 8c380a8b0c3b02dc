"""Random: uniform over the four actions, seeded per episode (as in the paper)."""

from __future__ import annotations

from typing import Any

import numpy as np

from skena_bench.agents import EpisodeStart


class RandomAgent:
    """Picks STOP, MOVE_FORWARD, TURN_LEFT or TURN_RIGHT uniformly; its generator is reseeded every episode."""

    name = "random"
    version = "1"
    privileged = False

    def __init__(self) -> None:
        self._rng = np.random.default_rng(0)

    def reset(self, start: EpisodeStart) -> None:
        self._rng = np.random.default_rng(start.seed)

    def act(self, observation: dict[str, Any]) -> int:
        return int(self._rng.integers(4))
