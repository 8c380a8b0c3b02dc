"""The FloDiff agent: a trained diffusion policy and a waypoint controller, through the runner's agent protocol.

Per step the agent computes the token of the new depth frame (kept for the ``context`` steps the frame stays in
the context, so each frame goes through the frame CNN once), the condition (frames, sketch stacked with the current
frame, odometry pose, markers) and the distance head's estimate, and:

- STOPs when the estimated distance to the goal is at most ``stop_distance`` (the checkpoint's, chosen on train
  episodes, see the model card; the success radius, 1 m, when it has none);
- otherwise re-plans when its plan is ``replan_every`` steps old, used up, or a forward move was blocked (the
  odometry did not change): ``horizon`` waypoints sampled by running DDPM's 10 reverse steps from noise drawn with
  a generator seeded by the runner's per-episode seed (a run is reproducible), kept in the start frame;
- and follows the plan: the first waypoint more than ``reach`` metres away, taken into the current frame by the
  odometry; a turn toward it when it lies more than half a turn off the heading, a step forward otherwise.

Batched (``reset_batch`` / ``act_batch``, see ``skena_bench.agents``): each slot keeps its own episode (frame tokens,
sketch, plan, generator, distances); a step computes the frame tokens, the conditions and the distances of the
slots that play in one pass, and the plans of those that re-plan in one sampling, each slot's noise drawn from its
own generator. The network's layers are swapped for ones whose every row gets the same bits at any batch size
(``FloDiffNet.make_rowwise``: linear layers a row's own product each, the U-Net's convolutions in oneDNN), so an
episode's actions depend neither on the batch nor on the episodes beside it. ``reset`` and ``act`` are a batch of
one, in slot 0.

Version 2 (this one) computes the trained network's function in another order than version 1 did: the U-Net's
convolutions in oneDNN at batch 1 too, and each FiLM layer split into the condition's part (once per plan) and the
diffusion step's part (kept per step; ``FloDiffNet.sample``). Outputs differ from version 1's in the last bits, so
its episodes were re-run; its agent time per step in 16 slots is about two thirds of version 1's
(``benchmarks/bench_agent_batch.py``).

Task versions: a checkpoint with ``heading_input`` (the shipped one) plays task v1 and reads ``sketch_heading``; one
trained with ``--task-version 2`` plays task v2 and never reads it (``task_versions`` follows the checkpoint).

``trace()`` gives the distance head's estimate per step, for the runner's ``--record``.
"""

from __future__ import annotations

import math
import warnings
from collections import deque
from dataclasses import dataclass, field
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


class Traced:
    """``module``'s method ``method`` as TorchScript traces, one per batch size, each made at its first call: the
    same computation at about half the per-call overhead of eager PyTorch, which dominates the agent's small
    batches (the U-Net's ten calls per plan above all). A trace keeps the shapes it was made at (the row loops of
    ``make_rowwise`` unroll), hence one per size; eager where tracing is not available."""

    def __init__(self, module: Any, method: str = "forward"):
        self.module, self.method = module, method
        self._calls: dict[int, Any] = {}

    def __call__(self, *inputs: Any) -> Any:
        if len(inputs[0]) not in self._calls:
            self._calls[len(inputs[0])] = self._trace(inputs)
        return self._calls[len(inputs[0])](*inputs)

    def _trace(self, inputs: tuple) -> Any:
        import torch

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # jit's deprecation notice and its notes on constant shape checks
                traced = torch.jit.trace_module(self.module, {self.method: inputs}, check_trace=False)
            return getattr(traced, self.method)
        except Exception:  # a torch without torch.jit.trace: eager is slower, never different
            return getattr(self.module, self.method)


@dataclass
class Slot:
    """One slot's episode, as the agent keeps it between steps."""

    generator: Any
    """The episode's ``torch.Generator``, seeded with its start's seed: its plans' noise."""
    turn: float
    """The task's turn, radians."""
    tokens: deque | None = None
    """The frame tokens of the last ``context`` steps, oldest first (None before the first step)."""
    sketch: dict[str, Any] = field(default_factory=dict)
    """The sketch and its markers as tensors (rows of one), from the first step on."""
    plan: np.ndarray | None = None
    """Waypoints in the start frame."""
    plan_age: int = 0
    last_pose: np.ndarray | None = None
    last_action: int = -1
    distances: list[float] = field(default_factory=list)
    """The distance head's estimate per step (the trace)."""

    def blocked(self, pose: np.ndarray) -> bool:
        """Whether the last action was a forward move that the odometry did not see."""
        return (
            self.last_action == FORWARD
            and self.last_pose is not None
            and float(np.hypot(*(pose[:2] - self.last_pose[:2]))) < 1e-6
        )

    def target(self, pose: np.ndarray, reach: float) -> np.ndarray | None:
        """The plan's first waypoint beyond ``reach``, in the agent's frame; None without one."""
        if self.plan is None:
            return None
        local = to_agent_frame(self.plan, pose)
        far = np.nonzero(np.hypot(local[:, 0], local[:, 1]) > reach)[0]
        return local[far[0]] if len(far) else None


class FloDiffAgent:
    """FloDiff with the sketch in the floor plan's place."""

    name = "flodiff"
    version = "2"
    privileged = False
    task_versions: tuple[str, ...] = ("1",)
    """The task versions it plays; set per instance from the checkpoint's config: ("1",) for a model that reads
    ``sketch_heading`` (``heading_input``: the shipped one), which task v2 does not give, else ("2",)."""
    replan_every = 4
    """Steps a plan is followed before the next one is sampled."""
    reach = 0.2
    """Waypoints nearer than this (metres) count as reached."""
    stop_distance = 1.0
    """STOP when the distance head's estimate is at most this (metres); a checkpoint's own value wins."""
    batch_size = 16
    """Episodes it asks to play at once: in 16 slots a step costs the agent less than half its time alone
    (``benchmarks/bench_agent_batch.py``)."""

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
        self.task_versions = (config.task_version,)
        self._torch = torch
        self.net = net.make_rowwise()
        self._frame_tokens = Traced(self.net.encoder, "frame_tokens")
        self._from_tokens = Traced(self.net.encoder, "from_tokens")
        self._denoise = Traced(self.net.noise, "denoise")
        self._step_films: dict[int, list] = {}
        self._scheduler = scheduler(config)
        self._slots: dict[int, Slot] = {}

    def reset(self, start: EpisodeStart) -> None:
        self.reset_batch({0: start})

    def act(self, observation: dict[str, Any]) -> int:
        return self.act_batch({0: observation})[0]

    def reset_batch(self, starts: dict[int, EpisodeStart]) -> None:
        for number, start in starts.items():
            generator = self._torch.Generator().manual_seed(int(start.seed))
            self._slots[number] = Slot(generator, math.radians(start.task.turn_degrees))

    def act_batch(self, observations: dict[int, dict[str, Any]]) -> list[int]:
        slots = [self._slots[number] for number in observations]
        views = list(observations.values())
        poses = [np.asarray(v["pose"], np.float64) for v in views]
        blocked = [slot.blocked(pose) for slot, pose in zip(slots, poses)]
        with self._torch.inference_mode():
            condition = self._condition(slots, views, poses)
            distances = [float(d) for d in self.net.predict_distance(condition)]
            going = [i for i, d in enumerate(distances) if d > self.stop_distance]
            targets = {i: slots[i].target(poses[i], self.reach) for i in going}
            stale = [i for i in going if blocked[i] or targets[i] is None or slots[i].plan_age >= self.replan_every]
            if stale:
                self._replan([slots[i] for i in stale], condition[stale], [poses[i] for i in stale])
                targets.update({i: slots[i].target(poses[i], self.reach) for i in stale})
        actions = []
        for i, (slot, pose, distance) in enumerate(zip(slots, poses, distances)):
            slot.distances.append(distance)
            if i in targets:
                slot.plan_age += 1
                target = targets[i]
                # A plan that ends where the agent stands (all waypoints within reach) leaves nothing to follow: turn.
                action = LEFT if target is None else controller_action(target, slot.turn)
            else:
                action = STOP
            slot.last_action, slot.last_pose = action, pose
            actions.append(action)
        return actions

    def _condition(self, slots: list[Slot], views: list[dict[str, Any]], poses: list[np.ndarray]):
        """The condition (B, token_dim) of each slot's step, its frame's token computed and kept."""
        torch = self._torch
        depth = torch.from_numpy(np.stack([np.asarray(v["depth"][..., 0], np.float32) for v in views]))
        short = self.config.context + 1 - len(depth)  # the frame CNN's fewest rows: see FloDiffNet.make_rowwise
        padded = torch.cat([depth, depth.new_zeros(short, *depth.shape[1:])]) if short > 0 else depth
        tokens = self._frame_tokens(padded)[: len(depth)]
        windows = []
        for i, (slot, view) in enumerate(zip(slots, views)):
            token = tokens[i : i + 1]
            if slot.tokens is None:  # the first step: its frame stands in for the missing past
                slot.tokens = deque([token] * self.config.context, maxlen=self.config.context)
                slot.sketch = self._sketch(view)
            windows.append(torch.cat([*slot.tokens, token]))
            slot.tokens.append(token)
        batch = {
            "depth": depth,
            "pose": torch.from_numpy(np.stack(poses).astype(np.float32)),
            **{key: torch.cat([slot.sketch[key] for slot in slots]) for key in slots[0].sketch},
        }
        return self.net.condition_from_tokens(torch.stack(windows), batch, self._from_tokens)

    def _sketch(self, view: dict[str, Any]) -> dict[str, Any]:
        """A slot's sketch and markers as tensors, rows of one (``sketch_heading`` only with ``heading_input``)."""
        torch = self._torch
        keys = ("sketch_start", "sketch_goal") + (("sketch_heading",) if self.config.heading_input else ())
        return {
            "sketch": torch.from_numpy(np.ascontiguousarray(view["sketch"].transpose(2, 0, 1)))[None],
            **{key: torch.from_numpy(np.asarray(view[key], np.float32).reshape(1, -1)) for key in keys},
        }

    def _replan(self, slots: list[Slot], condition, poses: list[np.ndarray]) -> None:
        """New plans for ``slots``, sampled together, each with its own generator (what it would draw alone)."""
        generators = [slot.generator for slot in slots]
        waypoints = self.net.sample(condition, self._scheduler, generators, self._denoise, self._step_films).numpy()
        for slot, pose, plan in zip(slots, poses, waypoints):
            slot.plan = to_start_frame(plan.astype(np.float64), pose)
            slot.plan_age = 0

    def trace(self, slot: int = 0) -> dict[str, list]:
        """The distance head's estimate (metres) at every step of the slot's episode."""
        return {"distance": list(self._slots[slot].distances)}
