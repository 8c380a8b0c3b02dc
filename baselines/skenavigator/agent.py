"""The SkeNavigator agents: a trained checkpoint playing through the runner's agent protocol.

Per step the agent adds the depth frame to its exploration map (from its odometry; no ground truth), feeds the
GRU, and picks its action with a generator seeded by the runner's per-episode seed (so a run is reproducible):
with the checkpoint's ``stop_threshold`` (chosen on train episodes, see the model card) it STOPs when the
policy's STOP probability reaches the threshold and otherwise samples among the three moves; without one it
samples from the whole policy. Imitation leaves STOP, one label per episode, a small probability everywhere,
which plain sampling turns into early stops. The sketch (and, with DAGP, its RMD tokens) is encoded once, at the
episode's first step. ``trace()`` gives DAGP's goal prediction at every step, in the start frame, for the
runner's ``--record``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from skena_baselines.checkpoints import CheckpointError, load_model

from skena_bench.agents import EpisodeStart

WEIGHTS = Path(__file__).parent / "weights"


class SkeNavigatorAgent:
    """The full model: depth + exploration map + sketch, with DAGP's goal prediction."""

    name = "skenavigator"
    version = "1"
    privileged = False
    variant = "full"
    greedy = False
    stop_threshold: float | None = None
    """Take the most likely action instead of sampling (sampling, seeded per episode, is what the results use)."""

    def __init__(self, checkpoint: str | None = None):
        import torch
        from skena_baselines.skenavigator.model import ModelConfig, SkeNavigatorNet

        from skena_bench.nav.mapping import ExplorationMap, MapConfig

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
        self._torch = torch
        if "stop_threshold" in saved.get("meta", {}):  # the decision rule chosen on train episodes (model card)
            self.stop_threshold = saved["meta"]["stop_threshold"]
        self.net = net
        self._map = ExplorationMap(MapConfig(size=config.map_size, cell=config.map_cell))
        self._generator = torch.Generator().manual_seed(0)
        self._code: dict[str, Any] | None = None
        self._state = self.net.initial_state(1)
        self._prev = 4
        self._goals: list[list[float]] = []

    def reset(self, start: EpisodeStart) -> None:
        self._generator.manual_seed(int(start.seed))
        self._map.reset()
        self._code = None
        self._state = self.net.initial_state(1)
        self._prev = 4
        self._goals = []

    def act(self, observation: dict[str, Any]) -> int:
        torch = self._torch
        with torch.inference_mode():
            first = self._code is None
            if first:
                sketch = np.ascontiguousarray(observation["sketch"].transpose(2, 0, 1))
                self._code = self.net.encode_sketch({
                    "sketch": torch.from_numpy(sketch)[None],
                    "sketch_start": torch.from_numpy(np.asarray(observation["sketch_start"], np.float32))[None],
                    "sketch_goal": torch.from_numpy(np.asarray(observation["sketch_goal"], np.float32))[None],
                    "sketch_heading": torch.from_numpy(np.asarray(observation["sketch_heading"], np.float32))[None],
                })  # fmt: skip
            self._map.update(observation["depth"], observation["pose"])
            obs = {
                "depth": torch.from_numpy(np.ascontiguousarray(observation["depth"][..., 0]))[None, None],
                "pose": torch.from_numpy(np.asarray(observation["pose"], np.float32))[None],
            }
            if self.config.use_rgb:
                obs["rgb"] = torch.from_numpy(np.ascontiguousarray(observation["rgb"].transpose(2, 0, 1)))[None]
            if self.config.use_map:
                obs["map"] = torch.from_numpy(np.stack([self._map.obstacles, self._map.explored]))[None]
            inputs, goal = self.net.step_inputs(obs, self._code, torch.tensor([self._prev]))
            logits, _, self._state = self.net.recurrent(inputs[None], self._state, torch.tensor([[float(first)]]))
            probs = torch.softmax(logits[0, 0], dim=0)
            if self.greedy:
                action = int(probs.argmax())
            elif self.stop_threshold is not None:
                if float(probs[0]) >= self.stop_threshold:
                    action = 0
                else:
                    action = 1 + int(torch.multinomial(probs[1:], 1, generator=self._generator))
            else:
                action = int(torch.multinomial(probs, 1, generator=self._generator))
        if goal is not None:
            self._goals.append([float(goal[0, 0]), float(goal[0, 1])])
        self._prev = action
        return action

    def trace(self) -> dict[str, list]:
        """DAGP's predicted goal per step (x forward, y left, metres, start frame); empty without DAGP."""
        return {"goal": [list(g) for g in self._goals]} if self._goals else {}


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
