"""The SkeNavigator agents: a trained checkpoint playing through the runner's agent protocol.

Per step the agent adds the depth frame to its exploration map (from its odometry; no ground truth), feeds the
GRU, and picks its action with a generator seeded by the runner's per-episode seed (so a run is reproducible):
with the checkpoint's ``stop_threshold`` (chosen on train episodes, see the model card) it STOPs when the
policy's STOP probability reaches the threshold and otherwise samples among the three moves; without one it
samples from the whole policy. Imitation leaves STOP, one label per episode, a small probability everywhere,
which plain sampling turns into early stops. A checkpoint with the distance head (task v2, issue 27) STOPs instead
when its predicted geodesic distance to the goal is at most ``stop_distance`` (the checkpoint's meta value, else
``STOP_DISTANCE``) and samples among the three moves otherwise. The sketch (and, with DAGP, its RMD tokens) is
encoded once, at the episode's first step. ``trace()`` gives DAGP's goal prediction at every step, in the start
frame, for the runner's ``--record``.

Batched (``reset_batch`` / ``act_batch``, see ``skena_bench.agents``): each slot keeps its own episode (map, sketch
code, GRU state, previous action, generator, goals); a step runs the encoders, DAGP and the GRU once over the
slots that play, after encoding together the sketches of those at their first step. The network's layers are
swapped for row-by-row ones (``SkeNavigatorNet.make_rowwise``): every row gets the bits a batch of one gives, so an
episode's actions depend neither on the batch nor on the episodes beside it. ``reset`` and ``act`` are a batch of
one, in slot 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from skena_baselines.checkpoints import CheckpointError, load_model

from skena_bench.agents import EpisodeStart

WEIGHTS = Path(__file__).parent / "weights"
FIRST_ACTION = 4
"""The previous action the policy sees at an episode's first step (the action embedding's extra entry)."""
STOP_DISTANCE = 0.8
"""Default ``stop_distance``, metres: STOP when the distance head predicts the goal this near (success is within
1 m; a checkpoint's meta ``stop_distance``, chosen on train episodes, overrides it)."""


@dataclass
class Slot:
    """One slot's episode, as the agent keeps it between steps."""

    generator: Any
    """The episode's ``torch.Generator``, seeded with its start's seed."""
    exploration: Any
    """Its ``ExplorationMap``."""
    state: Any
    """The GRU's hidden state, (1, 1, hidden)."""
    code: dict[str, Any] | None = None
    """``encode_sketch``'s output for the sketch (rows of one), from the first step on."""
    prev: int = FIRST_ACTION
    goals: list[list[float]] = field(default_factory=list)
    """DAGP's goal per step (the trace)."""


class SkeNavigatorAgent:
    """The full model: depth + exploration map + sketch, with DAGP's goal prediction."""

    name = "skenavigator"
    version = "1"
    privileged = False
    task_versions: tuple[str, ...] = ("1",)
    """The task versions it plays; set per instance from the checkpoint's config: ("1",) for a model that reads
    ``sketch_heading`` (``heading_input``: the shipped ones), which task v2 does not give, else ("2",)."""
    variant = "full"
    greedy = False
    """Take the most likely action instead of sampling (sampling, seeded per episode, is what the results use)."""
    stop_threshold: float | None = None
    """STOP when the policy's STOP probability reaches this (the checkpoint's meta ``stop_threshold``); None:
    sample from the whole policy. Not used with the distance head."""
    stop_distance: float = STOP_DISTANCE
    """With the distance head: STOP when the predicted distance to the goal is at most this, metres."""
    batch_size = 16
    """Episodes it asks to play at once: in 16 slots a step costs the agent less than half its time alone
    (``benchmarks/bench_agent_batch.py``)."""

    def __init__(self, checkpoint: str | None = None):
        import torch
        from skena_baselines.skenavigator.model import ModelConfig, SkeNavigatorNet

        path = Path(checkpoint) if checkpoint is not None else WEIGHTS / f"{self.name}.pt"
        hint = (f"train one with `python -m skena_baselines.skenavigator.train --variant {self.variant} ...` and "
                "pass --checkpoint RUN/model.pt")  # fmt: skip
        saved, config, net = load_model(path, "SkeNavigator", hint, ModelConfig, SkeNavigatorNet)
        if config.use_map != (self.variant in ("map", "full")) or config.use_dagp != (self.variant == "full"):
            raise CheckpointError(f"{path} holds a {saved.get('meta', {}).get('variant', '?')!r} model; the agent "
                                  f"{self.name!r} plays variant {self.variant!r}")  # fmt: skip
        torch.set_num_threads(1)
        self.checkpoint = str(path)
        self.config = config
        self.resolution = config.resolution
        self.sketch_size = config.sketch_size
        self.rgb = config.use_rgb
        self.task_versions = ("1",) if config.heading_input else ("2",)
        self._torch = torch
        if "stop_threshold" in saved.get("meta", {}):  # the decision rule chosen on train episodes (model card)
            self.stop_threshold = saved["meta"]["stop_threshold"]
        if "stop_distance" in saved.get("meta", {}):
            self.stop_distance = float(saved["meta"]["stop_distance"])
        self.net = net.make_rowwise()
        self._slots: dict[int, Slot] = {}

    def reset(self, start: EpisodeStart) -> None:
        self.reset_batch({0: start})

    def act(self, observation: dict[str, Any]) -> int:
        return self.act_batch({0: observation})[0]

    def reset_batch(self, starts: dict[int, EpisodeStart]) -> None:
        from skena_bench.nav.mapping import ExplorationMap, MapConfig

        for number, start in starts.items():
            exploration = ExplorationMap(MapConfig(size=self.config.map_size, cell=self.config.map_cell))
            generator = self._torch.Generator().manual_seed(int(start.seed))
            self._slots[number] = Slot(generator, exploration, self.net.initial_state(1))

    def act_batch(self, observations: dict[int, dict[str, Any]]) -> list[int]:
        torch = self._torch
        slots = [self._slots[number] for number in observations]
        views = list(observations.values())
        first = [slot.code is None for slot in slots]
        with torch.inference_mode():
            self._encode_sketches([s for s, f in zip(slots, first) if f], [v for v, f in zip(views, first) if f])
            for slot, view in zip(slots, views):
                slot.exploration.update(view["depth"], view["pose"])
            code = {key: torch.cat([slot.code[key] for slot in slots]) for key in slots[0].code}
            prev = torch.tensor([slot.prev for slot in slots])
            inputs, goal = self.net.step_inputs(self._step_tensors(slots, views), code, prev)
            state = torch.cat([slot.state for slot in slots], dim=1)
            logits, _, state, distance = self.net.heads(inputs[None], state, torch.tensor([[float(f) for f in first]]))
            actions = [self._choose(logits[0, i], slot.generator, None if distance is None else float(distance[0, i]))
                       for i, slot in enumerate(slots)]  # fmt: skip
        for i, (slot, action) in enumerate(zip(slots, actions)):
            slot.state = state[:, i : i + 1]
            slot.prev = action
            if goal is not None:
                slot.goals.append([float(goal[i, 0]), float(goal[i, 1])])
        return actions

    def _encode_sketches(self, slots: list[Slot], views: list[dict[str, Any]]) -> None:
        """The sketch code of the slots at their first step, encoded together."""
        if not slots:
            return
        torch = self._torch
        sketches = np.stack([np.ascontiguousarray(v["sketch"].transpose(2, 0, 1)) for v in views])
        keys = ("sketch_start", "sketch_goal") + (("sketch_heading",) if self.config.heading_input else ())
        code = self.net.encode_sketch({
            "sketch": torch.from_numpy(sketches),
            **{key: torch.from_numpy(np.stack([np.asarray(v[key], np.float32) for v in views])) for key in keys},
        })  # fmt: skip
        for i, slot in enumerate(slots):
            slot.code = {key: value[i : i + 1] for key, value in code.items()}

    def _step_tensors(self, slots: list[Slot], views: list[dict[str, Any]]) -> dict[str, Any]:
        """``step_inputs``' observation batch, a row per slot (the maps already updated)."""
        torch = self._torch
        obs = {
            "depth": torch.from_numpy(np.stack([np.ascontiguousarray(v["depth"][..., 0]) for v in views]))[:, None],
            "pose": torch.from_numpy(np.stack([np.asarray(v["pose"], np.float32) for v in views])),
        }
        if self.config.use_rgb:
            obs["rgb"] = torch.from_numpy(np.stack([np.ascontiguousarray(v["rgb"].transpose(2, 0, 1)) for v in views]))
        if self.config.use_map:
            maps = [np.stack([slot.exploration.obstacles, slot.exploration.explored]) for slot in slots]
            obs["map"] = torch.from_numpy(np.stack(maps))
        return obs

    def _choose(self, logits: Any, generator: Any, distance: float | None = None) -> int:
        """One slot's action from its logits (4,), its own generator and, with the distance head, its predicted
        distance to the goal in metres (see the module docstring)."""
        torch = self._torch
        probs = torch.softmax(logits, dim=0)
        if distance is not None:  # the distance head decides STOP; the policy picks the move
            if distance <= self.stop_distance:
                return 0
            if self.greedy:
                return 1 + int(probs[1:].argmax())
            return 1 + int(torch.multinomial(probs[1:], 1, generator=generator))
        if self.greedy:
            return int(probs.argmax())
        if self.stop_threshold is not None:
            if float(probs[0]) >= self.stop_threshold:
                return 0
            return 1 + int(torch.multinomial(probs[1:], 1, generator=generator))
        return int(torch.multinomial(probs, 1, generator=generator))

    def trace(self, slot: int = 0) -> dict[str, list]:
        """DAGP's predicted goal per step of the slot's episode (x forward, y left, metres, start frame); empty
        without DAGP."""
        goals = self._slots[slot].goals
        return {"goal": [list(g) for g in goals]} if goals else {}


class SkeNavigatorMapAgent(SkeNavigatorAgent):
    """Ablation: depth + exploration map + sketch, no DAGP."""

    name = "skenavigator-map"
    variant = "map"


class SkeNavigatorDepthAgent(SkeNavigatorAgent):
    """Ablation: depth + sketch only (no map, no DAGP)."""

    name = "skenavigator-depth"
    variant = "depth"


class SkeNavigatorRGBDAgent(SkeNavigatorAgent):
    """Ablation: RGB-D + sketch (no map, no DAGP); needs a renderer that draws RGB."""

    name = "skenavigator-rgbd"
    variant = "rgbd"
