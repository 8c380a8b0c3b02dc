"""SkeNavigator's network: encoders, DAGP (the dual-map aligned goal predictor) and the GRU actor-critic.

One class, ``SkeNavigatorNet``, serves the full model and its ablations (``ModelConfig``): depth only, RGB-D,
depth + exploration map, and depth + map + DAGP (SPEC section 6). It is used in three ways:

- ``encode_sketch`` once per episode: the sketch CNN's features, the marker vector and, with DAGP, the sketch's
  RMD tokens after self-attention with the goal (and start) embeddings added. Nothing of it is recomputed per step.
- ``step_inputs`` per step (a batch of steps of any episodes): depth (and RGB) and map features, DAGP's goal
  prediction in the start frame, and the GRU's input vector.
- ``recurrent`` over time: the GRU (512 units) with the hidden state zeroed where an episode starts, then the
  actor (4 action logits) and critic heads.

The agents call the same three on a batch of episodes, a row each, after ``make_rowwise()``: each row then gets the
bits a batch of one gives, so an episode plays the same alone or batched.

Frames. The exploration map and DAGP's goal are in the episode's start frame (x forward, y left, metres;
``skena_bench.nav.mapping``). The sketch is in its own image frame with unknown scale; each sketch keypoint's
position is also given to DAGP relative to the start marker, turned by the start heading into the start frame's
axes (so sketch and map keypoints differ only by the sketch's unknown scale). That, and a learnable start
embedding beside the goal embedding the paper describes, are our additions to DAGP as published.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from skena_baselines.common import rotate, sketch_to_start_frame
from skena_baselines.rowwise import PerRow, rowwise
from skena_baselines.skenavigator.rmd import lattice, ray_descriptors, sketch_obstacles
from torch import nn
from torch.nn import functional as F

from skena_bench.torch_layers import small_cnn  # NatureCNN at a quarter width, as the SB3 extractor uses

POSE_SCALE = 10.0
"""Metres per unit of positions as the network sees them (an apartment spans about ten metres)."""
MAX_DEPTH = 5.0
"""Depth is divided by this (the task's clipping range ends at 5 m)."""
ACTIONS = 4


@dataclass(frozen=True)
class ModelConfig:
    """The architecture; a checkpoint stores it, so an agent rebuilds exactly what was trained."""

    use_map: bool = True
    """Encode the exploration map (the ``-map`` ablation and the full model)."""
    use_dagp: bool = True
    """Predict the goal with DAGP and feed it to the policy (the full model; needs ``use_map``)."""
    use_rgb: bool = False
    """Stack the RGB image onto depth (the ``-rgbd`` ablation)."""
    resolution: int = 64
    """Depth (and RGB) side, pixels."""
    sketch_size: int = 128
    """Sketch side the network reads, pixels (the env is asked for this size)."""
    map_size: int = 64
    """Exploration map side, cells (the start at its centre)."""
    map_cell: float = 0.5
    """Exploration map cell, metres (64 cells of 0.5 m reach 16 m each way; coarse, and 4x cheaper than 0.25 m for
    the map CNN and RMD: the depth image carries the near detail)."""
    cnn_features: int = 256
    """Output width of each image encoder."""
    hidden: int = 512
    """GRU hidden units (as published)."""
    lattice: int = 9
    """RMD keypoints per side (9 x 9 as published)."""
    rays: int = 8
    """RMD rays per keypoint (as published)."""
    token_dim: int = 32
    """Width of DAGP's attention tokens."""
    heads: int = 4
    """Attention heads in DAGP."""

    def __post_init__(self) -> None:
        if self.use_dagp and not self.use_map:
            raise ValueError("use_dagp needs use_map: DAGP aligns the sketch with the exploration map")

    def to_dict(self) -> dict:
        return asdict(self)


class DAGP(nn.Module):
    """The dual-map aligned goal predictor: goal in the start frame from the exploration map's and sketch's RMDs."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        c = config
        self.config = c
        token_in = c.rays + 2 + 2  # ray distances, keypoint (x, y) on its map, keypoint in start-frame axes
        self.map_tokens = nn.Sequential(
            nn.Linear(token_in, c.token_dim), nn.ReLU(), nn.Linear(c.token_dim, c.token_dim)
        )
        self.sketch_tokens = nn.Sequential(
            nn.Linear(token_in, c.token_dim), nn.ReLU(), nn.Linear(c.token_dim, c.token_dim)
        )
        layer = {"d_model": c.token_dim, "nhead": c.heads, "dim_feedforward": 2 * c.token_dim, "batch_first": True}
        self.map_self = nn.TransformerEncoderLayer(dropout=0.0, **layer)
        self.sketch_self = nn.TransformerEncoderLayer(dropout=0.0, **layer)
        self.goal_embedding = nn.Parameter(torch.randn(c.token_dim) * 0.1)
        self.start_embedding = nn.Parameter(torch.randn(c.token_dim) * 0.1)
        self.cross = nn.MultiheadAttention(c.token_dim, c.heads, batch_first=True)
        self.head = nn.Sequential(nn.Linear(2 * c.token_dim + 3, c.token_dim), nn.ReLU(), nn.Linear(c.token_dim, 1))
        keypoints = lattice(c.lattice, c.lattice)  # (K, 2) map coordinates, x right (= -y), y down (= -x)
        half = c.map_size * c.map_cell / 2
        metres = torch.stack([(0.5 - keypoints[:, 1]) * 2 * half, (0.5 - keypoints[:, 0]) * 2 * half], dim=1)
        self.register_buffer("keypoints", keypoints, persistent=False)
        self.register_buffer("map_keypoints_m", metres, persistent=False)  # start frame (x forward, y left)

    def encode_sketch(self, sketch: torch.Tensor, start: torch.Tensor, goal: torch.Tensor, heading: torch.Tensor):
        """Sketch tokens (B, K, d) after self-attention, with the goal and start embeddings at their keypoints."""
        rmd = ray_descriptors(sketch_obstacles(sketch), self.config.lattice, self.config.lattice, self.config.rays)
        aligned = sketch_to_start_frame(self.keypoints[None].expand(len(sketch), -1, -1), start, heading)
        tokens = self.sketch_tokens(torch.cat([rmd, aligned], dim=2))
        tokens = tokens + self._at_nearest(goal) * self.goal_embedding + self._at_nearest(start) * self.start_embedding
        return self.sketch_self(tokens)

    def _at_nearest(self, point: torch.Tensor) -> torch.Tensor:
        """(B, K, 1): 1 at the keypoint nearest each (x, y) sketch point, 0 elsewhere."""
        nearest = torch.cdist(point[:, None], self.keypoints[None].expand(len(point), -1, -1))[:, 0].argmin(1)
        return F.one_hot(nearest, self.keypoints.shape[0]).float()[..., None]

    def forward(self, obstacles: torch.Tensor, sketch_tokens: torch.Tensor, marker_goal: torch.Tensor):
        """Goal (B, 2) in the start frame, metres, and the keypoint weights (B, K), for maps (B, M, M)."""
        rmd = ray_descriptors(obstacles, self.config.lattice, self.config.lattice, self.config.rays)
        own = self.map_keypoints_m[None].expand(len(obstacles), -1, -1) / POSE_SCALE
        queries = self.map_self(self.map_tokens(torch.cat([rmd, own], dim=2)))
        attended, _ = self.cross(queries, sketch_tokens, sketch_tokens, need_weights=False)
        prior = marker_goal[:, None].expand(-1, queries.shape[1], -1)
        logits = self.head(torch.cat([queries, attended, prior], dim=2))[..., 0]
        weights = torch.softmax(logits, dim=1)
        return weights @ self.map_keypoints_m, weights


class SkeNavigatorNet(nn.Module):
    """Encoders, DAGP and the GRU actor-critic (see the module docstring for the three ways it is called)."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        c = config
        self.config = c
        self.view = small_cnn(1 + 3 * c.use_rgb, c.resolution, c.cnn_features)
        self.sketch = small_cnn(3, c.sketch_size, c.cnn_features)
        self.map = small_cnn(2, c.map_size, c.cnn_features) if c.use_map else None
        self.dagp = DAGP(c) if c.use_dagp else None
        self.action_embedding = nn.Embedding(ACTIONS + 1, 16)  # the previous action; ACTIONS at an episode's start
        width = c.cnn_features * (2 + c.use_map) + self.MARKERS + 4 + 16 + (5 if c.use_dagp else 0)
        self.gru = nn.GRU(width, c.hidden)
        self.actor = nn.Linear(c.hidden, ACTIONS)
        self.critic = nn.Linear(c.hidden, 1)
        nn.init.orthogonal_(self.actor.weight, 0.01)
        nn.init.zeros_(self.actor.bias)

    MARKERS = 9
    """Width of the marker vector: start, goal, sin and cos of the heading, goal from start in start-frame axes, and
    its length."""

    def encode_sketch(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Once per episode: ``features`` (B, F), ``markers`` (B, 9) and, with DAGP, ``tokens`` (B, K, d).

        ``obs`` holds ``sketch`` (B, 3, S, S) uint8 and ``sketch_start``, ``sketch_goal`` (B, 2),
        ``sketch_heading`` (B, 1).
        """
        sketch = obs["sketch"]
        start, goal, heading = obs["sketch_start"], obs["sketch_goal"], obs["sketch_heading"].reshape(-1)
        if sketch.shape[-1] != self.config.sketch_size:
            sketch = F.interpolate(sketch.float(), size=self.config.sketch_size, mode="area").round().to(torch.uint8)
        from_start = sketch_to_start_frame(goal[:, None], start, heading)[:, 0]
        markers = torch.cat(
            [start, goal, torch.sin(heading)[:, None], torch.cos(heading)[:, None], from_start,
             from_start.norm(dim=1, keepdim=True)], dim=1,
        )  # fmt: skip
        code = {"features": self.sketch(sketch.float() / 255.0), "markers": markers}
        if self.dagp is not None:
            code["tokens"] = self.dagp.encode_sketch(sketch, start, goal, heading)
        return code

    def step_inputs(
        self,
        obs: dict[str, torch.Tensor],
        code: dict[str, torch.Tensor],
        prev_action: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The GRU's input (N, width) for N steps and DAGP's goal (N, 2) in the start frame (None without DAGP).

        ``obs``: ``depth`` (N, 1, H, W) metres, ``rgb`` (N, 3, H, W) uint8 with ``use_rgb``, ``map`` (N, 2, M, M)
        bool (obstacles, explored) with ``use_map``, ``pose`` (N, 3); ``code``: ``encode_sketch``'s output for
        the episode of each step (rows aligned with the steps); ``prev_action`` (N,) in 0..4.
        """
        view = obs["depth"] / MAX_DEPTH
        if self.config.use_rgb:
            view = torch.cat([view, obs["rgb"].float() / 255.0], dim=1)
        pose = obs["pose"]
        parts = [
            self.view(view),
            code["features"],
            code["markers"],
            pose[:, :2] / POSE_SCALE,
            torch.sin(pose[:, 2:]),
            torch.cos(pose[:, 2:]),
            self.action_embedding(prev_action),
        ]
        goal = None
        if self.map is not None:
            parts.append(self.map(obs["map"].float()))
        if self.dagp is not None:
            goal, _ = self.dagp(obs["map"][:, 0], code["tokens"], code["markers"][:, 6:9])
            relative = rotate(goal - pose[:, :2], -pose[:, 2]) / POSE_SCALE
            yaw = torch.atan2(relative[:, 1], relative[:, 0])
            parts += [relative, relative.norm(dim=1, keepdim=True), torch.sin(yaw)[:, None], torch.cos(yaw)[:, None]]
        return torch.cat(parts, dim=1), goal

    def make_rowwise(self) -> SkeNavigatorNet:
        """This net with its layers swapped in place for ones that compute a batch row by row as a batch of one
        does, bit for bit (``skena_baselines.rowwise``): for the agents, which step episodes batched and must act in
        each as they would alone. Training keeps the batched layers. Returns the net."""
        for part in (self.view, self.sketch, self.map, self.dagp):
            if part is not None:
                rowwise(part)
        self.gru, self.actor, self.critic = (PerRow(m, dim=1) for m in (self.gru, self.actor, self.critic))  # (T, B)
        return self

    def initial_state(self, batch: int) -> torch.Tensor:
        """The GRU's zero state (1, batch, hidden)."""
        return torch.zeros(1, batch, self.config.hidden)

    def recurrent(
        self, inputs: torch.Tensor, state: torch.Tensor, starts: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(logits (T, B, 4), values (T, B), final state) over inputs (T, B, width) from ``state`` (1, B, hidden).

        ``starts`` (T, B) is 1 where a step is an episode's first: the state is zeroed before it (CleanRL's
        ``ppo_atari_lstm.py`` does the same with its done flags). A run of steps with no start inside goes
        through the GRU in one call.
        """
        outputs = []
        if not bool(starts[1:].any()):
            state = state * (1.0 - starts[0]).reshape(1, -1, 1)
            out, state = self.gru(inputs, state)
            outputs = [out]
        else:
            for t in range(inputs.shape[0]):
                state = state * (1.0 - starts[t]).reshape(1, -1, 1)
                out, state = self.gru(inputs[t : t + 1], state)
                outputs.append(out)
        hidden = torch.cat(outputs, dim=0)
        return self.actor(hidden), self.critic(hidden)[..., 0], state


def goal_loss(predicted: torch.Tensor, true: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """The L2 goal loss: mean squared distance between predicted and true goals, in units of ``POSE_SCALE``."""
    squared = ((predicted - true) / POSE_SCALE).pow(2).sum(-1)
    if mask is None:
        return squared.mean()
    return (squared * mask).sum() / mask.sum().clamp(min=1.0)
