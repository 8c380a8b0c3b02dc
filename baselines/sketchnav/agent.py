"""sketchnav: a training-free sketch navigator. It registers the sketch against its own map, plans on both and
stops where the sketch puts the goal.

It is not privileged: it reads only the observation (depth, sketch, markers, the heading where the task gives
one, odometry). Per episode:

1. **The sketch as a map** (``sketchmap``): ink to walls, markers removed, door gaps kept, a distance field.
2. **A belief over the sketch-to-world transform** (``belief``): particles over scale, per-axis anisotropy, shear
   and rotation, anchored at the start marker, scored against the exploration map (``skena_bench.nav.mapping``)
   with a likelihood field, re-scored, resampled and jittered as the map grows.
3. **Planning** (``planner``): fast marching over the observed obstacles and the sketch's walls under the best
   transform, toward the goal marker mapped into the world; re-planned every few steps, on a blocked move and
   when the goal estimate moves.
4. **STOP** where the belief puts the goal within ``stop_radius``; the first arrival is checked by a look around
   (a full turn that feeds the belief what lies around the goal) before it stops.

It looks around once at the start too: a full turn on the spot maps the start room before the first fit.
Every parameter is in ``SketchNavConfig`` and was chosen on train episodes (``baselines/sketchnav/README.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from skena_baselines.sketchnav.belief import BeliefConfig, TransformBelief
from skena_baselines.sketchnav.planner import Plan, Planner, PlannerConfig
from skena_baselines.sketchnav.sketchmap import InkConfig, SketchMap, read_sketch

from skena_bench.agents import EpisodeStart
from skena_bench.nav.mapping import ExplorationMap, MapConfig

STOP, FORWARD, LEFT, RIGHT = 0, 1, 2, 3


@dataclass(frozen=True)
class SketchNavConfig:
    """Every knob of the navigator (chosen on train episodes: README)."""

    resolution: int = 64
    """Depth image side the agent asks for, pixels."""
    map_size: int = 800
    """Exploration map side, cells of ``map_cell`` (800 x 5 cm reach 20 m each way from the start)."""
    map_cell: float = 0.05
    """Exploration map cell, metres."""
    stop_radius: float = 0.4
    """STOP when the goal estimate lies this close, metres."""
    arrival_looks: int = 1
    """Full turns on the spot at an arrival before stopping there (each refines the belief near the goal)."""
    update_every: int = 6
    """Steps between belief updates while travelling."""
    start_rounds: int = 6
    """Re-score and resample rounds after the first look around."""
    look_rounds: int = 3
    """Rounds after an arrival's look around."""
    replan_every: int = 5
    """Steps between re-plans (also on a blocked move, and when the goal estimate moves by ``replan_shift``)."""
    replan_shift: float = 0.3
    """A goal estimate that moves this far triggers a re-plan, metres."""
    heading_tolerance_degrees: float = 16.0
    """Move forward when the planned heading is this close to the agent's, else turn toward it."""
    tight_inflation: float = 0.1
    """The planner's margin when the agent is cut off from the goal with the full one, metres."""
    bump_distance: float = 0.3
    """A refused forward move marks an obstacle this far ahead, metres."""
    belief: BeliefConfig = field(default_factory=BeliefConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    ink: InkConfig = field(default_factory=InkConfig)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


class _Episode:
    """One episode's state: the map, the sketch, the belief and the motion bookkeeping."""

    def __init__(self, start: EpisodeStart, config: SketchNavConfig, planner: Planner):
        self.task = start.task
        self.rng = np.random.default_rng(start.seed)
        self.map = ExplorationMap(MapConfig(size=config.map_size, cell=config.map_cell, camera=start.task.camera))
        self.bumps = np.zeros((planner.size, planner.size), dtype=bool)
        self.sketch: SketchMap | None = None
        self.belief: TransformBelief | None = None
        self.step = 0
        self.look = start.task.turns_per_revolution  # the look around at the start
        self.looks_at_arrival = 0
        self.queue: list[int] = []
        """Actions of a recovery manoeuvre still to play."""
        self.bump_streak = 0
        """Refused forward moves in a row."""
        self.last_action: int | None = None
        self.last_pose: np.ndarray | None = None
        self.pooled: tuple[np.ndarray, np.ndarray] | None = None
        """This step's map pooled to planning cells (obstacles, explored), made when first needed."""
        self.plan: Plan | None = None
        self.plan_step = -(10**9)
        self.plan_goal: np.ndarray | None = None
        self.goals: list[list[float] | None] = []
        self.scales: list[float] = []


class SketchNavAgent:
    """The training-free sketch navigator (module docstring); one episode state per slot."""

    name = "sketchnav"
    version = "2"
    privileged = False
    batch_size = 1
    """Nothing is shared between episodes, so the runner plays it one slot per instance."""

    def __init__(self, checkpoint: str | None = None, config: SketchNavConfig | None = None):
        if checkpoint is not None:
            raise ValueError("sketchnav needs no training and takes no checkpoint; leave --checkpoint out")
        self.config = config or SketchNavConfig()
        self.resolution = self.config.resolution
        self._planner = Planner(self.config.map_size, self.config.map_cell, self.config.planner)
        self._ep: _Episode | None = None

    # -- the agent protocol ------------------------------------------------------------------------------------
    def reset(self, start: EpisodeStart) -> None:
        self._ep = _Episode(start, self.config, self._planner)

    def act(self, observation: dict[str, Any]) -> int:
        ep = self._ep
        if ep is None:
            raise RuntimeError("act() before reset(): the runner calls reset(start) at every episode's start")
        action = self._act(ep, observation)
        ep.goals.append(None if ep.belief is None else [float(v) for v in ep.belief.goal()])
        ep.scales.append(math.nan if ep.belief is None else ep.belief.scale())
        ep.last_action = action
        ep.step += 1
        return action

    def trace(self) -> dict[str, list] | None:
        """The goal estimate (start frame) and the best scale (pixels per metre) before every action."""
        if self._ep is None:
            return None
        return {"goal": list(self._ep.goals), "scale": list(self._ep.scales)}

    # -- one step ---------------------------------------------------------------------------------------------
    def _act(self, ep: _Episode, obs: dict[str, Any]) -> int:
        cfg = self.config
        if ep.sketch is None:
            ep.sketch = read_sketch(obs, cfg.ink)
            ep.belief = TransformBelief(ep.sketch, ep.rng, cfg.belief)
        belief = ep.belief
        assert belief is not None
        pose = np.asarray(obs["pose"], dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(pose)):
            raise ValueError(f"pose={pose.tolist()}: the odometry must be finite (x, y, yaw)")
        bumped = False
        if ep.last_action == FORWARD and ep.last_pose is not None:
            if math.hypot(*(pose[:2] - ep.last_pose[:2])) < 0.3 * ep.task.forward_step:
                self._mark_bump(ep, ep.last_pose)
                bumped = True
                ep.bump_streak += 1
            else:
                ep.bump_streak = 0
        ep.last_pose = pose
        ep.map.update(obs["depth"], pose)
        ep.pooled = None
        x, y, yaw = pose
        if ep.step >= ep.task.max_steps - 1:
            return STOP  # the last step: a STOP can still succeed, a truncation cannot
        if ep.queue:
            return ep.queue.pop(0)
        if ep.look > 0:
            ep.look -= 1
            if ep.look == 0:
                rounds = cfg.start_rounds if belief.updates == 0 else cfg.look_rounds
                belief.update(*self._points(ep), rounds=rounds)
            return LEFT
        if ep.step % cfg.update_every == 0:
            belief.update(*self._points(ep))
        goal = belief.goal()
        if math.hypot(goal[0] - x, goal[1] - y) <= cfg.stop_radius:
            if ep.looks_at_arrival < cfg.arrival_looks:
                ep.looks_at_arrival += 1
                ep.look = ep.task.turns_per_revolution - 1
                return LEFT
            return STOP
        moved = ep.plan_goal is None or math.hypot(*(goal - ep.plan_goal)) > cfg.replan_shift
        if ep.plan is None or bumped or moved or ep.step - ep.plan_step >= cfg.replan_every:
            self._replan(ep, goal, (x, y))
        heading = None if ep.plan is None else self._planner.heading(ep.plan, x, y)
        if heading is None:
            return LEFT if ep.rng.random() < 0.5 else FORWARD  # cut off from the goal: look for a way
        err = _wrap(heading - yaw)
        if abs(err) <= math.radians(cfg.heading_tolerance_degrees):
            if ep.bump_streak >= 2:
                # The plan keeps driving into what refuses the move (a door frame caught by the body's side, clutter
                # below the map's obstacle band): turn away, step, and let the plan take over again.
                turn = LEFT if ep.rng.random() < 0.5 else RIGHT
                ep.queue = [turn] * int(ep.rng.integers(1, 4)) + [FORWARD]
                ep.bump_streak = 0
                return ep.queue.pop(0)
            return FORWARD
        return LEFT if err > 0 else RIGHT

    def _mark_bump(self, ep: _Episode, pose: np.ndarray) -> None:
        """A refused forward move: an obstacle across the way, ``bump_distance`` ahead and as wide as the agent."""
        d = self.config.bump_distance
        c, s = math.cos(pose[2]), math.sin(pose[2])
        for lateral in np.linspace(-0.2, 0.2, 5):
            bx, by = pose[0] + d * c - lateral * s, pose[1] + d * s + lateral * c
            r, q = self._planner.to_cell(bx, by)
            if 0 <= r < ep.bumps.shape[0] and 0 <= q < ep.bumps.shape[1]:
                ep.bumps[r, q] = True
        ep.plan = None

    def _pooled(self, ep: _Episode) -> tuple[np.ndarray, np.ndarray]:
        if ep.pooled is None:
            ep.pooled = (self._planner.pooled(ep.map.obstacles), self._planner.pooled(ep.map.explored))
        return ep.pooled

    def _points(self, ep: _Episode) -> tuple[np.ndarray, np.ndarray]:
        """Start-frame centres of planning cells holding obstacles, and of cells seen free (evenly thinned)."""
        pl = self._planner
        obstacles, explored = self._pooled(ep)
        near = cv2.dilate(obstacles.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        free = explored & ~near
        out = []
        for mask in (obstacles, free):
            r, c = np.nonzero(mask)
            if len(r) > self.config.belief.max_points:
                keep = np.linspace(0, len(r) - 1, self.config.belief.max_points).astype(np.int64)
                r, c = r[keep], c[keep]
            px, py = pl.to_point(r, c)
            out.append(np.stack([px, py], 1))
        return out[0], out[1]

    def _replan(self, ep: _Episode, goal: np.ndarray, here: tuple[float, float]) -> None:
        pl = self._planner
        belief, sketch = ep.belief, ep.sketch
        assert belief is not None and sketch is not None
        matrix = belief.matrix()
        walls = sketch.walls
        size = sketch.size

        def sketch_wall(x: np.ndarray, y: np.ndarray) -> np.ndarray:
            col = sketch.start[0] + matrix[0, 0] * x + matrix[0, 1] * y
            row = sketch.start[1] + matrix[1, 0] * x + matrix[1, 1] * y
            inside = (col >= 0) & (col < size) & (row >= 0) & (row < size)
            out = np.zeros(x.shape, dtype=bool)
            out[inside] = walls[row[inside].astype(np.int64), col[inside].astype(np.int64)]
            return out

        seen, explored = self._pooled(ep)
        free = explored & ~seen
        target = (float(goal[0]), float(goal[1]))
        # Cut off from the goal (a door narrower than the inflation makes it, bumps that sealed a gap): plan again
        # with a thinner margin, then without the bumps, which are forgotten from then on.
        for inflation, bumps in (
            (None, True),
            (self.config.tight_inflation, True),
            (self.config.tight_inflation, False),
        ):
            obstacles = seen | ep.bumps if bumps else seen
            ep.plan = pl.plan(obstacles, free, target, [here, (0.0, 0.0)], sketch_wall, inflation)
            if ep.plan is not None and math.isfinite(pl.time_at(ep.plan, *here)):
                break
            if not bumps:
                ep.bumps[:] = False
        ep.plan_step = ep.step
        ep.plan_goal = goal.copy()
