"""SkeNavigator's network: encoders, DAGP (the dual-map aligned goal predictor) and the GRU actor-critic.

One class, ``SkeNavigatorNet``, serves the full model and its ablations (``ModelConfig``): depth only, RGB-D,
depth + exploration map, and depth + map + DAGP (SPEC section 6). It is used in three ways:

- ``encode_sketch`` once per episode: the sketch CNN's features, the marker vector and, with DAGP, the sketch's
  RMD tokens after self-attention with the goal (and start) embeddings added. Nothing of it is recomputed per step.
- ``step_inputs`` per step (a batch of steps of any episodes): depth (and RGB) and map features, DAGP's goal
  prediction in the start frame, and the GRU's input vector.
- ``recurrent`` over time: the GRU (512 units) with the hidden state zeroed where an episode starts, then the
  actor (4 action logits) and critic heads; ``heads`` is the same with, under ``distance_head``, the predicted
  distance to the goal too (a ``Heads`` tuple).

The agents call the same three on a batch of episodes, a row each, after ``make_rowwise()``: each row then gets the
bits a batch of one gives, so an episode plays the same alone or batched.

Frames. The exploration map and DAGP's goal are in the episode's start frame (x forward, y left, metres;
``skena_bench.nav.mapping``). The sketch is in its own image frame with unknown scale; each sketch keypoint's
position is also given to DAGP relative to the start marker, turned by the start heading into the start frame's
axes (so sketch and map keypoints differ only by the sketch's unknown scale). That, and a learnable start
embedding beside the goal embedding the paper describes, are our additions to DAGP as published.

Task v2 (issue 27; ``ModelConfig`` options, all off by default so the shipped task-v1 checkpoints, whose configs
lack them, rebuild exactly as trained): no start heading (``heading_input=False``: sketch geometry stays in the
sketch's image axes, and DAGP must find the rotation from the maps), an explored/unknown channel in the map's RMD
tokens (``map_explored``), no marker-offset input to DAGP's head (``dagp_marker_prior=False``), a distance-to-goal
head on the GRU for the STOP decision (``distance_head``) and the goal loss in metres (``goal_loss_metres``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import NamedTuple

import torch
from skena_baselines.common import rotate, sketch_relative_to_start, sketch_to_start_frame
from skena_baselines.rowwise import PerRow, rowwise
from skena_baselines.skenavigator.rmd import lattice, ray_descriptors, sketch_obstacles, unknown_ray_distances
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
    heading_input: bool = True
    """Read the start heading (``sketch_heading``, task v1). False (task v2, which gives none): nothing reads it;
    the marker vector is start, goal, the goal-from-start offset in the sketch's image axes and its length (7
    numbers, not 9), and DAGP's sketch keypoints are given relative to the start marker in image axes, not turned
    into the start frame: DAGP has to find the sketch's rotation from the two maps."""
    map_explored: bool = False
    """Give DAGP's map RMD tokens an explored/unknown channel (needs ``use_dagp``): per ray, the distance to the
    first unknown (never seen) cell, as a fraction of the ray's range like the obstacle distance, from the map's
    explored channel. Without it a ray into unseen space reads as free space, so DAGP cannot tell open floor from
    what it has not looked at."""
    dagp_marker_prior: bool = True
    """Feed DAGP's head the sketch's goal-from-start marker offset (the marker vector's last 3 numbers) beside each
    map keypoint's tokens (the shipped models' undeclared shortcut: DAGP learned to read the goal off the markers
    and the scale, not to align the maps). False: the head sees the attended tokens only."""
    distance_head: bool = False
    """A linear head on the GRU output predicting the geodesic distance to the goal, metres (``POSE_SCALE`` times
    a softplus: non-negative); ``heads`` returns it and the agent STOPs when it is at most its ``stop_distance``."""
    goal_loss_metres: bool = False
    """``goal_loss`` as a Huber loss (delta 1 m) on the Euclidean goal error in metres, instead of the squared
    error in units of ``POSE_SCALE`` (which all but ignores errors under a few metres)."""

    def __post_init__(self) -> None:
        if self.use_dagp and not self.use_map:
            raise ValueError("use_dagp needs use_map: DAGP aligns the sketch with the exploration map")
        if self.map_explored and not self.use_dagp:
            raise ValueError("map_explored needs use_dagp: the explored channel goes into DAGP's map RMD tokens")

    def to_dict(self) -> dict:
        return asdict(self)


class DAGP(nn.Module):
    """The dual-map aligned goal predictor: goal in the start frame from the exploration map's and sketch's RMDs."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        c = config
        self.config = c
        token_in = c.rays + 2 + 2  # ray distances, keypoint (x, y) on its map, keypoint in start-frame axes
        map_in = token_in + (c.rays if c.map_explored else 0)  # and the distances to the first unknown cell
        self.map_tokens = nn.Sequential(nn.Linear(map_in, c.token_dim), nn.ReLU(), nn.Linear(c.token_dim, c.token_dim))
        self.sketch_tokens = nn.Sequential(
            nn.Linear(token_in, c.token_dim), nn.ReLU(), nn.Linear(c.token_dim, c.token_dim)
        )
        layer = {"d_model": c.token_dim, "nhead": c.heads, "dim_feedforward": 2 * c.token_dim, "batch_first": True}
        self.map_self = nn.TransformerEncoderLayer(dropout=0.0, **layer)
        self.sketch_self = nn.TransformerEncoderLayer(dropout=0.0, **layer)
        self.goal_embedding = nn.Parameter(torch.randn(c.token_dim) * 0.1)
        self.start_embedding = nn.Parameter(torch.randn(c.token_dim) * 0.1)
        self.cross = nn.MultiheadAttention(c.token_dim, c.heads, batch_first=True)
        prior = PRIOR if c.dagp_marker_prior else 0
        self.head = nn.Sequential(nn.Linear(2 * c.token_dim + prior, c.token_dim), nn.ReLU(), nn.Linear(c.token_dim, 1))
        keypoints = lattice(c.lattice, c.lattice)  # (K, 2) map coordinates, x right (= -y), y down (= -x)
        half = c.map_size * c.map_cell / 2
        metres = torch.stack([(0.5 - keypoints[:, 1]) * 2 * half, (0.5 - keypoints[:, 0]) * 2 * half], dim=1)
        self.register_buffer("keypoints", keypoints, persistent=False)
        self.register_buffer("map_keypoints_m", metres, persistent=False)  # start frame (x forward, y left)

    def encode_sketch(
        self, sketch: torch.Tensor, start: torch.Tensor, goal: torch.Tensor, heading: torch.Tensor | None = None
    ):
        """Sketch tokens (B, K, d) after self-attention, with the goal and start embeddings at their keypoints.

        Each keypoint carries its position relative to the start marker: turned by ``heading`` (B,) into the start
        frame's axes with ``heading_input``, in the sketch's image axes without (``heading`` is then not read).
        """
        rmd = ray_descriptors(sketch_obstacles(sketch), self.config.lattice, self.config.lattice, self.config.rays)
        points = self.keypoints[None].expand(len(sketch), -1, -1)
        if self.config.heading_input:
            if heading is None:
                raise ValueError("this DAGP reads the start heading (heading_input): pass the sketch_heading")
            aligned = sketch_to_start_frame(points, start, heading)
        else:
            aligned = sketch_relative_to_start(points, start)
        tokens = self.sketch_tokens(torch.cat([rmd, aligned], dim=2))
        tokens = tokens + self._at_nearest(goal) * self.goal_embedding + self._at_nearest(start) * self.start_embedding
        return self.sketch_self(tokens)

    def _at_nearest(self, point: torch.Tensor) -> torch.Tensor:
        """(B, K, 1): 1 at the keypoint nearest each (x, y) sketch point, 0 elsewhere."""
        nearest = torch.cdist(point[:, None], self.keypoints[None].expand(len(point), -1, -1))[:, 0].argmin(1)
        return F.one_hot(nearest, self.keypoints.shape[0]).float()[..., None]

    def forward(
        self,
        obstacles: torch.Tensor,
        sketch_tokens: torch.Tensor,
        marker_goal: torch.Tensor | None = None,
        explored: torch.Tensor | None = None,
    ):
        """Goal (B, 2) in the start frame, metres, and the keypoint weights (B, K), for maps (B, M, M).

        ``marker_goal`` (B, 3), the marker vector's goal-from-start offset and length, is read with
        ``dagp_marker_prior`` only; ``explored`` (B, M, M), the map's explored channel, with ``map_explored`` only.
        """
        c = self.config
        if c.dagp_marker_prior and marker_goal is None:
            raise ValueError("this DAGP's head reads the marker offset (dagp_marker_prior): pass marker_goal")
        if c.map_explored and explored is None:
            raise ValueError("this DAGP reads the map's explored channel (map_explored): pass explored")
        rmd = ray_descriptors(obstacles, c.lattice, c.lattice, c.rays)
        own = self.map_keypoints_m[None].expand(len(obstacles), -1, -1) / POSE_SCALE
        parts = [rmd, own]
        if c.map_explored:
            assert explored is not None
            parts.append(unknown_ray_distances(explored, c.lattice, c.lattice, c.rays))
        queries = self.map_self(self.map_tokens(torch.cat(parts, dim=2)))
        attended, _ = self.cross(queries, sketch_tokens, sketch_tokens, need_weights=False)
        head_in = [queries, attended]
        if c.dagp_marker_prior:
            assert marker_goal is not None
            head_in.append(marker_goal[:, None].expand(-1, queries.shape[1], -1))
        logits = self.head(torch.cat(head_in, dim=2))[..., 0]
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
        self.markers_width = marker_width(c)
        width = c.cnn_features * (2 + c.use_map) + self.markers_width + 4 + 16 + (5 if c.use_dagp else 0)
        self.gru = nn.GRU(width, c.hidden)
        self.actor = nn.Linear(c.hidden, ACTIONS)
        self.critic = nn.Linear(c.hidden, 1)
        nn.init.orthogonal_(self.actor.weight, 0.01)
        nn.init.zeros_(self.actor.bias)
        self.distance = nn.Linear(c.hidden, 1) if c.distance_head else None  # made after the others: same init

    MARKERS = 9
    """Width of the marker vector with ``heading_input`` (task v1): start, goal, sin and cos of the heading, goal
    from start in start-frame axes, and its length. Without the heading it is ``MARKERS_NO_HEADING``; a net's own
    width is ``markers_width`` (``marker_width(config)``)."""
    MARKERS_NO_HEADING = 7
    """Width of the marker vector without ``heading_input`` (task v2): start, goal, goal from start in the sketch's
    image axes (x right, y down), and its length."""

    def encode_sketch(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Once per episode: ``features`` (B, F), ``markers`` (B, ``markers_width``) and, with DAGP, ``tokens``
        (B, K, d).

        ``obs`` holds ``sketch`` (B, 3, S, S) uint8 and ``sketch_start``, ``sketch_goal`` (B, 2), and with
        ``heading_input`` ``sketch_heading`` (B, 1); without it ``sketch_heading`` is never read (task v2 gives
        none; a task-v2 demonstration stores NaN there).
        """
        sketch = obs["sketch"]
        start, goal = obs["sketch_start"], obs["sketch_goal"]
        if sketch.shape[-1] != self.config.sketch_size:
            sketch = F.interpolate(sketch.float(), size=self.config.sketch_size, mode="area").round().to(torch.uint8)
        heading = None
        if self.config.heading_input:
            if "sketch_heading" not in obs:
                raise ValueError("this SkeNavigator reads the start heading (heading_input, task v1) and the "
                                 "observation has no sketch_heading: play it under --task-version 1")  # fmt: skip
            heading = obs["sketch_heading"].reshape(-1)
            from_start = sketch_to_start_frame(goal[:, None], start, heading)[:, 0]
            markers = torch.cat(
                [start, goal, torch.sin(heading)[:, None], torch.cos(heading)[:, None], from_start,
                 from_start.norm(dim=1, keepdim=True)], dim=1,
            )  # fmt: skip
        else:
            from_start = sketch_relative_to_start(goal[:, None], start)[:, 0]
            markers = torch.cat([start, goal, from_start, from_start.norm(dim=1, keepdim=True)], dim=1)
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
            prior = code["markers"][:, -PRIOR:] if self.config.dagp_marker_prior else None  # goal from start, length
            explored = obs["map"][:, 1] if self.config.map_explored else None
            goal, _ = self.dagp(obs["map"][:, 0], code["tokens"], prior, explored)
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
        if self.distance is not None:
            self.distance = PerRow(self.distance, dim=1)
        return self

    def initial_state(self, batch: int) -> torch.Tensor:
        """The GRU's zero state (1, batch, hidden)."""
        return torch.zeros(1, batch, self.config.hidden)

    def recurrent(
        self, inputs: torch.Tensor, state: torch.Tensor, starts: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(logits (T, B, 4), values (T, B), final state): ``heads`` without the distance."""
        out = self.heads(inputs, state, starts)
        return out.logits, out.values, out.state

    def heads(self, inputs: torch.Tensor, state: torch.Tensor, starts: torch.Tensor) -> Heads:
        """The GRU over inputs (T, B, width) from ``state`` (1, B, hidden), then every head (``Heads``).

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
        distance = None
        if self.distance is not None:
            distance = POSE_SCALE * F.softplus(self.distance(hidden)[..., 0])
        return Heads(self.actor(hidden), self.critic(hidden)[..., 0], state, distance)


class Heads(NamedTuple):
    """What ``SkeNavigatorNet.heads`` returns."""

    logits: torch.Tensor
    """(T, B, 4) action logits."""
    values: torch.Tensor
    """(T, B) the critic's values."""
    state: torch.Tensor
    """(1, B, hidden) the GRU's state after the last step."""
    distance: torch.Tensor | None
    """(T, B) predicted geodesic distance to the goal, metres (>= 0); None without ``distance_head``."""


PRIOR = 3
"""Width of DAGP's marker prior: the marker vector's last numbers, the goal from the start marker and its length."""


def marker_width(config: ModelConfig) -> int:
    """Width of the marker vector ``encode_sketch`` gives for ``config`` (with or without the heading)."""
    return SkeNavigatorNet.MARKERS if config.heading_input else SkeNavigatorNet.MARKERS_NO_HEADING


def goal_loss(
    predicted: torch.Tensor, true: torch.Tensor, mask: torch.Tensor | None = None, metres: bool = False
) -> torch.Tensor:
    """DAGP's goal loss over goals (N, 2) in metres, averaged over the steps (those where ``mask`` is 1).

    By default (the shipped models) the L2 loss: the squared distance in units of ``POSE_SCALE``. With ``metres``
    (``ModelConfig.goal_loss_metres``) a Huber loss with delta 1 m on the Euclidean error in metres: quadratic
    under 1 m, so it is smooth where the error vanishes, then linear, so a far-off goal does not swamp the rest.
    """
    if metres:
        error = ((predicted - true).pow(2).sum(-1) + 1e-12).sqrt()
        per_step = torch.where(error < 1.0, 0.5 * error.pow(2), error - 0.5)
    else:
        per_step = ((predicted - true) / POSE_SCALE).pow(2).sum(-1)
    if mask is None:
        return per_step.mean()
    return (per_step * mask).sum() / mask.sum().clamp(min=1.0)


def distance_loss(predicted: torch.Tensor, true: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """The distance head's loss: L1 between log(1 + d) of the predicted and true geodesic distances (metres), so an
    error of a metre counts near the goal, where STOP is decided, more than 20 m away; averaged over the steps
    (those where ``mask`` is 1)."""
    per_step = (torch.log1p(predicted) - torch.log1p(true)).abs()
    if mask is None:
        return per_step.mean()
    return (per_step * mask).sum() / mask.sum().clamp(min=1.0)
