"""Oracle: the shortest-path expert with the true pose and map; privileged, an upper bound."""

from __future__ import annotations

from typing import Any

from skena_bench.agents import EpisodeStart
from skena_bench.nav.expert import ShortestPathExpert


class OracleAgent:
    """Follows the planned shortest path with the task's own moves and stops within 0.9 m of the goal."""

    name = "oracle"
    version = "1"
    privileged = True

    def reset(self, start: EpisodeStart) -> None:
        if start.privileged is None:
            raise RuntimeError("the oracle needs privileged access; the runner grants it to privileged agents")
        self._access = start.privileged
        grid = self._access.scene.navigability(start.task.agent_radius, start.task.grid_cell, start.task.agent_height)
        self._expert = ShortestPathExpert(grid, start.task, can_move=self._access.can_move)

    def act(self, observation: dict[str, Any]) -> int:
        x, y, yaw = self._access.true_pose()
        return self._expert.act(self._access.geodesic, x, y, yaw)
