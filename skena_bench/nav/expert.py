"""The shortest-path expert: the next discrete action toward the goal."""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable

from skena_bench.config import TaskConfig
from skena_bench.core import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from skena_bench.nav.geodesic import GeodesicField
from skena_bench.scenes.grid import NavGrid


def segment_surely_free(grid: NavGrid, x0: float, y0: float, x1: float, y1: float) -> bool:
    """Whether the body can certainly move along the segment: every half-cell sample is in a surely-free cell."""
    n = max(1, math.ceil(math.hypot(x1 - x0, y1 - y0) / (grid.cell / 2)))
    return all(grid.is_surely_free(x0 + (x1 - x0) * k / n, y0 + (y1 - y0) * k / n) for k in range(1, n + 1))


class ShortestPathExpert:
    """Plans the fewest-action route to the goal with the task's own moves (privileged: true pose).

    It runs weighted A* over agent states (position, heading) using exactly the discrete
    actions the agent has, with the geodesic field as the heuristic, so it never
    gets caught at doorway corners the way a one-step greedy follower does. Forward
    moves are checked with ``can_move`` when one is given (the oracle passes the
    PyBullet world's own sweep test, so it plans in exactly the free space the
    env uses); otherwise they must stay in surely-free grid cells (every point of
    the cell clear of geometry by the body radius). Either way they never collide.
    The plan is reused while the agent follows it and redone otherwise.
    """

    QUANTUM = 0.02
    """Positions closer than this are the same search state, metres."""
    TURN_COST = 0.05
    """Cost of a turn relative to a forward step: path length comes first (it is what SPL charges),
    fewer turns second."""

    def __init__(
        self,
        grid: NavGrid,
        task: TaskConfig | None = None,
        stop_distance: float | None = None,
        max_expansions: int = 60_000,
        heuristic_weight: float = 1.5,
        can_move: Callable[[float, float, float, float], bool] | None = None,
    ):
        self.grid = grid
        self.task = task or TaskConfig()
        self.stop_distance = 0.9 * self.task.success_distance if stop_distance is None else stop_distance
        self.max_expansions = max_expansions
        self.heuristic_weight = heuristic_weight
        self.can_move = can_move or (lambda x0, y0, x1, y1: segment_surely_free(grid, x0, y0, x1, y1))
        self._plan: list[tuple[int, tuple[float, float, float]]] = []

    def act(self, field: GeodesicField, x: float, y: float, yaw: float) -> int:
        """The next action for an agent at (x, y) facing ``yaw`` (radians, world frame)."""
        if field.distance(x, y) <= self.stop_distance:
            self._plan = []
            return STOP
        if self._plan:
            action, (px, py, pyaw) = self._plan[0]
            if abs(px - x) < 1e-6 and abs(py - y) < 1e-6 and abs(math.remainder(pyaw - yaw, 2 * math.pi)) < 1e-6:
                self._plan.pop(0)
                return action
        self._plan = self.plan(field, x, y, yaw)
        if not self._plan:
            return TURN_LEFT
        return self._plan.pop(0)[0]

    def plan(
        self, field: GeodesicField, x: float, y: float, yaw: float
    ) -> list[tuple[int, tuple[float, float, float]]]:
        """Actions from (x, y, yaw) to within ``stop_distance``, each with the state it is taken in.

        The cost is path length plus a small charge per turn; the heuristic is the
        geodesic distance left, weighted by ``heuristic_weight`` (> 1 trades a little
        optimality for far fewer expansions). Empty when the goal cannot be reached
        within the expansion budget.
        """
        t = self.task
        n = t.turns_per_revolution
        step = t.forward_step
        dirs = [(math.cos(yaw + 2 * math.pi * k / n), math.sin(yaw + 2 * math.pi * k / n)) for k in range(n)]
        q = self.QUANTUM
        turn_cost = self.TURN_COST * step

        def h(px: float, py: float) -> float:
            return self.heuristic_weight * max(0.0, field.distance(px, py) - self.stop_distance)

        start = (x, y, 0)
        open_heap = [(h(x, y), 0, 0, start)]
        parents: dict[tuple[int, int, int], tuple[tuple[int, int, int] | None, int, tuple[float, float, int]]] = {}
        start_key = (round(x / q), round(y / q), 0)
        parents[start_key] = (None, -1, start)
        best_g = {start_key: 0}
        counter = 0
        expansions = 0
        while open_heap and expansions < self.max_expansions:
            _, g, _, (px, py, k) = heapq.heappop(open_heap)
            key = (round(px / q), round(py / q), k)
            if g > best_g.get(key, math.inf):
                continue
            expansions += 1
            if field.distance(px, py) <= self.stop_distance:
                return self._unwind(parents, key, yaw, n)
            moves = [(TURN_LEFT, px, py, (k + 1) % n, turn_cost), (TURN_RIGHT, px, py, (k - 1) % n, turn_cost)]
            nx, ny = px + step * dirs[k][0], py + step * dirs[k][1]
            if self.can_move(px, py, nx, ny):
                moves.append((MOVE_FORWARD, nx, ny, k, step))
            for action, sx, sy, sk, cost in moves:
                skey = (round(sx / q), round(sy / q), sk)
                sg = g + cost
                if sg < best_g.get(skey, math.inf):
                    best_g[skey] = sg
                    parents[skey] = (key, action, (sx, sy, sk))
                    counter += 1
                    heapq.heappush(open_heap, (sg + h(sx, sy), sg, counter, (sx, sy, sk)))
        return []

    @staticmethod
    def _unwind(parents, key, yaw0: float, n: int) -> list[tuple[int, tuple[float, float, float]]]:
        steps = []
        while True:
            parent, action, _ = parents[key]
            if parent is None:
                break
            px, py, pk = parents[parent][2]
            steps.append((action, (px, py, yaw0 + 2 * math.pi * pk / n)))
            key = parent
        return steps[::-1]


def greedy_action(
    field: GeodesicField,
    x: float,
    y: float,
    yaw: float,
    task: TaskConfig,
    can_move: Callable[[float, float, float, float], bool],
    stop_distance: float | None = None,
    forward_preference: float = 0.7,
) -> int:
    """The action of a greedy geodesic follower at (x, y) facing ``yaw``, from the field alone (cheap).

    Like Habitat's ShortestPathFollower: STOP within ``stop_distance`` (0.9 of the success distance)
    of the goal; otherwise look one forward step ahead along each of the task's headings and find the
    movable one that ends geodesically nearest the goal. Step forward if it is straight ahead, or if
    going straight gains at least ``forward_preference`` of that best step's gain (a turn costs an
    action too); else turn toward it by the shorter way. With 0.7 it takes the planning
    ``ShortestPathExpert``'s action on 98 % of that expert's own steps (20 val_seen_low episodes),
    and alone it reaches the goal on all of them. It costs one field lookup per heading and a few
    ``can_move`` checks, so it can label every step of training; the planner costs milliseconds when
    it must replan.
    """
    stop = 0.9 * task.success_distance if stop_distance is None else stop_distance
    here = field.distance(x, y)
    if here <= stop:
        return STOP
    n, step = task.turns_per_revolution, task.forward_step
    ahead = []
    for k in range(n):
        heading = yaw + 2 * math.pi * k / n
        nx, ny = x + step * math.cos(heading), y + step * math.sin(heading)
        ahead.append((field.distance(nx, ny), k, nx, ny))
    best = next(((d, k) for d, k, nx, ny in sorted(ahead) if d < here and can_move(x, y, nx, ny)), None)
    if best is None:
        return TURN_LEFT  # no step gets nearer (a corner the body cannot cut): turn and look again
    straight, _, sx, sy = ahead[0]
    if best[1] == 0 or (here - straight >= forward_preference * (here - best[0]) and can_move(x, y, sx, sy)):
        return MOVE_FORWARD
    return TURN_LEFT if best[1] <= n // 2 else TURN_RIGHT
