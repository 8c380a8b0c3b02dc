"""The FloDiff agent: a trained diffusion policy and a waypoint controller, through the runner's agent protocol.

Per step the agent adds the depth frame to its context, computes the condition (frames, sketch stacked with the
current frame, odometry pose, markers) and the distance head's estimate, and:

- STOPs when the estimated distance to the goal is at most ``stop_distance`` (the checkpoint's, chosen on train
  episodes, see the model card; the success radius, 1 m, when it has none);
- otherwise re-plans when its plan is ``replan_every`` steps old, used up, or a forward move was blocked (the
  odometry did not change): ``horizon`` waypoints sampled by running DDPM's 10 reverse steps from noise drawn with
  a generator seeded by the runner's per-episode seed (a run is reproducible), kept in the start frame;
- and follows the plan: the first waypoint more than ``reach`` metres away, taken into the current frame by the
  odometry; a turn toward it when it lies more than half a turn off the heading, a step forward otherwise.

``trace()`` gives the distance head's estimate per step, for the runner's ``--record``.
"""

from __future__ import annotations

import math
import warnings
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
from skena_baselines.checkpoints import CheckpointError as CheckpointError  # the agent's error, importable here
from skena_baselines.checkpoints import load_model

from skena_bench.agents import EpisodeStart

WEIGHTS = Path(__file__).parent / "weights"
STOP, FORWARD, LEFT, RIGHT = 0, 1, 2, 3


def to_start_frame(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Points (K, 2) in the frame of an agent at odometry ``pose`` (x, y, yaw) -> the start frame."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.stack([pose[0] + c * points[:, 0] - s * points[:, 1], pose[1] + s * points[:, 0] + c * points[:, 1]], 1)


def to_agent_frame(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Points (K, 2) in the start frame -> the frame of an agent at odometry ``pose``."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = points - pose[None, :2]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], 1)


def controller_action(target: np.ndarray, turn_radians: float) -> int:
    """Toward a target (x forward, y left) in the agent's frame: turn while it is over half a turn off, else forward."""
    bearing = math.atan2(float(target[1]), float(target[0]))
    if bearing > turn_radians / 2:
        return LEFT
    if bearing < -turn_radians / 2:
        return RIGHT
    return FORWARD


def traced(net, config):
    """TorchScript traces of the encoder and the U-Net (the same computation at about half the per-call overhead
    of eager PyTorch, which dominates at batch 1); (None, None), i.e. eager, where tracing is not available."""
    import torch
    from skena_baselines.flodiff.model import VECTOR

    c = config
    encoder_inputs = (
        torch.zeros(1, c.context + 1, c.resolution, c.resolution),
        torch.zeros(1, 3, c.sketch_size, c.sketch_size, dtype=torch.uint8),
        torch.zeros(1, VECTOR),
    )
    noise_inputs = (torch.zeros(1, c.horizon, 2), torch.zeros(1, dtype=torch.long), torch.zeros(1, c.token_dim))
    try:
        with warnings.catch_warnings(), torch.inference_mode():
            warnings.simplefilter("ignore")  # jit's deprecation notice and its notes on constant shape checks
            return (torch.jit.trace(net.encoder, encoder_inputs, check_trace=False),
                    torch.jit.trace(net.noise, noise_inputs, check_trace=False))  # fmt: skip
    except Exception:  # a torch without torch.jit.trace: eager is slower, never different
        return None, None


class FloDiffAgent:
    """FloDiff with the sketch in the floor plan's place."""

    name = "flodiff"
    version = "1"
    privileged = False
    replan_every = 4
    """Steps a plan is followed before the next one is sampled."""
    reach = 0.2
    """Waypoints nearer than this (metres) count as reached."""
    stop_distance = 1.0
    """STOP when the distance head's estimate is at most this (metres); a checkpoint's own value wins."""

    def __init__(self, checkpoint: str | None = None):
        import torch
        from skena_baselines.flodiff.model import FloDiffConfig, FloDiffNet, scheduler

        path = Path(checkpoint) if checkpoint is not None else WEIGHTS / f"{self.name}.pt"
        hint = ("train one with `python -m skena_baselines.flodiff.train --out RUN --demos DEMOS` and pass "
                "--checkpoint RUN/model.pt")  # fmt: skip
        saved, config, net = load_model(path, "FloDiff", hint, FloDiffConfig, FloDiffNet)
        torch.set_num_threads(1)
        meta = saved.get("meta", {})
        if "stop_distance" in meta:
            self.stop_distance = float(meta["stop_distance"])
        if "replan_every" in meta:
            self.replan_every = int(meta["replan_every"])
        self.checkpoint = str(path)
        self.config = config
        self.resolution = config.resolution
        self.sketch_size = config.sketch_size
        self._torch = torch
        self.net = net
        self._encoder, self._noise = traced(net, config)
        self._scheduler = scheduler(config)
        self._generator = torch.Generator().manual_seed(0)
        self._frames: deque[np.ndarray] = deque(maxlen=config.context + 1)
        self._turn = math.radians(30.0)
        self._sketch: dict[str, Any] = {}
        self._reset_plan()

    def _reset_plan(self) -> None:
        self._plan: np.ndarray | None = None  # waypoints in the start frame
        self._plan_age = 0
        self._last_pose: np.ndarray | None = None
        self._last_action = -1
        self._distances: list[float] = []

    def reset(self, start: EpisodeStart) -> None:
        self._generator.manual_seed(int(start.seed))
        self._turn = math.radians(start.task.turn_degrees)
        self._frames.clear()
        self._sketch = {}
        self._reset_plan()

    def act(self, observation: dict[str, Any]) -> int:
        torch = self._torch
        pose = np.asarray(observation["pose"], np.float64)
        depth = np.asarray(observation["depth"][..., 0], np.float32)
        if not self._frames:
            self._frames.extend([depth] * self._frames.maxlen)  # the first frame stands in for the missing past
            sketch = np.ascontiguousarray(observation["sketch"].transpose(2, 0, 1))
            self._sketch = {
                "sketch": torch.from_numpy(sketch)[None],
                **{k: torch.from_numpy(np.asarray(observation[k], np.float32).reshape(1, -1))
                   for k in ("sketch_start", "sketch_goal", "sketch_heading")},
            }  # fmt: skip
        else:
            self._frames.append(depth)
        blocked = (
            self._last_action == FORWARD
            and self._last_pose is not None
            and float(np.hypot(*(pose[:2] - self._last_pose[:2]))) < 1e-6
        )
        with torch.inference_mode():
            batch = {
                "depth": torch.from_numpy(np.stack(self._frames))[None],
                "pose": torch.from_numpy(pose.astype(np.float32))[None],
                **self._sketch,
            }
            condition = self.net.condition(batch, self._encoder)
            distance = float(self.net.predict_distance(condition)[0])
            self._distances.append(distance)
            if distance <= self.stop_distance:
                return self._done(STOP, pose)
            target = self._target(pose)
            if blocked or target is None or self._plan_age >= self.replan_every:
                waypoints = self.net.sample(condition, self._scheduler, self._generator, self._noise)[0].numpy()
                self._plan = to_start_frame(waypoints.astype(np.float64), pose)
                self._plan_age = 0
                target = self._target(pose)
        self._plan_age += 1
        # A plan that ends where the agent stands (all waypoints within reach) leaves nothing to follow: turn.
        action = LEFT if target is None else controller_action(target, self._turn)
        return self._done(action, pose)

    def _target(self, pose: np.ndarray) -> np.ndarray | None:
        """The plan's first waypoint beyond ``reach``, in the agent's frame; None without one."""
        if self._plan is None:
            return None
        local = to_agent_frame(self._plan, pose)
        far = np.nonzero(np.hypot(local[:, 0], local[:, 1]) > self.reach)[0]
        return local[far[0]] if len(far) else None

    def _done(self, action: int, pose: np.ndarray) -> int:
        self._last_action = action
        self._last_pose = pose
        return action

    def trace(self) -> dict[str, list]:
        """The distance head's estimate (metres) at every step."""
        return {"distance": list(self._distances)}
