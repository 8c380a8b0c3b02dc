"""FloDiff's networks, scaled to a CPU: the condition encoder, the 1-D conditional U-Net and the distance head.

FloDiff (FloNa, "Floor Plan Guided Embodied Visual Navigation") is a NoMaD-style diffusion policy conditioned on a
floor plan; SkeNa's paper feeds it the sketch in the floor plan's place. As here:

- **Condition.** Each of the current and ``context`` past depth frames through one small CNN (FloDiff uses
  EfficientNet-B0 per frame; on this CPU a quarter-width NatureCNN, ``skena_bench.torch_layers.small_cnn``), one
  token each; the sketch stacked with the current frame (resized to the sketch) through a second CNN, one token;
  one token of the odometry pose and the sketch's markers (start, goal, start heading, and the goal in the start
  arrow's axes; without ``heading_input``, task v2's markers only: start, goal, and the goal from the start in the
  sketch's image axes with its length).
  A small transformer fuses the tokens (with a learned position embedding per slot) and their mean is the condition.
- **Noise prediction.** A 1-D U-Net over ``horizon`` future 2-D waypoints in the agent's frame (x forward, y left,
  divided by ``waypoint_scale``), every residual block FiLM-conditioned on the condition and the diffusion step
  (the design of diffusion_policy's ``ConditionalUnet1D``, written here at a smaller size).
- **Distance head.** An MLP from the condition to the geodesic distance to the goal, metres.

The DDPM noise schedule is ``diffusers``' ``DDPMScheduler`` (``scheduler()``), as FloDiff and NoMaD use it.

The agent computes each frame's token once (``ConditionEncoder.frame_tokens``) and the rest of the condition per step
(``from_tokens``), on a batch of episodes, a row each, after ``make_rowwise()``: each row then gets the bits a batch of
one gives, so an episode plays the same alone or batched.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import torch
from skena_baselines.common import sketch_relative_to_start, sketch_to_start_frame
from skena_baselines.rowwise import RowGemm, onednn, row_gemm, rowwise
from torch import nn
from torch.nn import functional as F

from skena_bench.errors import InvalidArgument
from skena_bench.torch_layers import small_cnn

VECTOR = 12
"""Width of the pose-and-markers input with ``heading_input`` (task v1): pose (x, y over pose_scale, sin and cos
yaw), start and goal markers, sin and cos of the start heading, the goal in the start arrow's axes (sketch units).
Without the heading it is ``VECTOR_NO_HEADING`` (``vector_width(config)``)."""
VECTOR_NO_HEADING = 11
"""Width of the pose-and-markers input without ``heading_input`` (task v2): pose, start and goal markers, the goal
from the start in the sketch's image axes (x right, y down; sketch units) and its length."""


@dataclass(frozen=True)
class FloDiffConfig:
    """The sizes of a FloDiff model (saved in every checkpoint; an agent rebuilds the model from it)."""

    resolution: int = 64
    """Depth frames, pixels (square)."""
    sketch_size: int = 128
    """Sketch side, pixels."""
    context: int = 3
    """Past depth frames besides the current one (FloDiff's context size)."""
    horizon: int = 8
    """Future waypoints predicted."""
    waypoint_stride: int = 2
    """Env steps between two waypoints of an expert trajectory."""
    waypoint_scale: float = 4.0
    """Metres that count as 1 in the normalised waypoints (the reach of ``horizon * waypoint_stride`` steps)."""
    token_dim: int = 128
    """Width of every token and of the condition."""
    layers: int = 2
    """Transformer layers fusing the tokens."""
    heads: int = 4
    """Attention heads."""
    unet_dims: tuple[int, ...] = (64, 128)
    """Channels of the U-Net's levels (each level after the first halves the horizon)."""
    unet_blocks: int = 1
    """FiLM residual blocks per U-Net level and in its middle (diffusion_policy has 2; 1 halves the CPU time of
    the 10 denoising calls of every plan)."""
    kernel_size: int = 3
    """Temporal kernel of the U-Net's convolutions."""
    step_dim: int = 64
    """Width of the diffusion step's sinusoidal embedding."""
    diffusion_steps: int = 10
    """DDPM steps, for training and for sampling (as published)."""
    max_depth: float = 5.0
    """Depth divisor (the camera's far clip)."""
    pose_scale: float = 10.0
    """Odometry metres that count as 1 in the pose input."""
    heading_input: bool = True
    """Read the start heading (``sketch_heading``, task v1; the shipped checkpoint, whose config lacks the key). False
    (task v2, which gives none): nothing reads it, and the markers go in as ``VECTOR_NO_HEADING`` numbers, not
    turned into the start arrow's axes."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "unet_dims", tuple(int(d) for d in self.unet_dims))  # a list, read back from a file
        if self.horizon % 2 ** (len(self.unet_dims) - 1):
            raise InvalidArgument(
                f"horizon {self.horizon} must be divisible by 2^{len(self.unet_dims) - 1} (the U-Net halves it "
                f"{len(self.unet_dims) - 1} times); pick a multiple or fewer unet_dims"
            )

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @property
    def task_version(self) -> str:
        """The task version a model of this config plays and is trained on: "1" with ``heading_input``, else "2"."""
        return "1" if self.heading_input else "2"


def vector_width(config: FloDiffConfig) -> int:
    """Width of the pose-and-markers input for ``config`` (with or without the heading)."""
    return VECTOR if config.heading_input else VECTOR_NO_HEADING


def scheduler(config: FloDiffConfig):
    """The DDPM noise scheduler of FloDiff: ``squaredcos_cap_v2``, epsilon prediction, clipped samples."""
    from diffusers import DDPMScheduler

    return DDPMScheduler(
        num_train_timesteps=config.diffusion_steps,
        beta_schedule="squaredcos_cap_v2",
        clip_sample=True,
        prediction_type="epsilon",
    )


def condition_vector(
    pose: torch.Tensor,
    sketch_start: torch.Tensor,
    sketch_goal: torch.Tensor,
    sketch_heading: torch.Tensor | None,
    pose_scale: float,
) -> torch.Tensor:
    """(B, VECTOR) with a ``sketch_heading`` (B, 1), else (B, VECTOR_NO_HEADING): the odometry pose and the sketch's
    markers, as the condition encoder reads them. ``sketch_heading`` None: the heading-free markers of task v2."""
    pose_part = [pose[:, :2] / pose_scale, torch.sin(pose[:, 2:3]), torch.cos(pose[:, 2:3]), sketch_start, sketch_goal]
    if sketch_heading is None:
        from_start = sketch_relative_to_start(sketch_goal[:, None], sketch_start)[:, 0]
        return torch.cat([*pose_part, from_start, from_start.norm(dim=1, keepdim=True)], dim=1)
    heading = sketch_heading.reshape(-1)
    goal_axes = sketch_to_start_frame(sketch_goal[:, None], sketch_start, heading)[:, 0]
    return torch.cat([*pose_part, torch.sin(heading)[:, None], torch.cos(heading)[:, None], goal_axes], dim=1)


class ConditionEncoder(nn.Module):
    """Depth frames, sketch and pose/markers -> one (B, token_dim) condition."""

    def __init__(self, config: FloDiffConfig):
        super().__init__()
        c = config
        self.config = c
        self.frame = small_cnn(1, c.resolution, c.token_dim)
        self.sketch = small_cnn(4, c.sketch_size, c.token_dim)
        width = vector_width(c)
        self.vector = nn.Sequential(nn.Linear(width, c.token_dim), nn.ReLU(), nn.Linear(c.token_dim, c.token_dim))
        self.position = nn.Parameter(torch.randn(c.context + 3, c.token_dim) * 0.02)
        layer = nn.TransformerEncoderLayer(
            c.token_dim, c.heads, dim_feedforward=2 * c.token_dim, dropout=0.0, batch_first=True, norm_first=True
        )
        self.fuse = nn.TransformerEncoder(layer, c.layers, enable_nested_tensor=False)

    def forward(self, depth: torch.Tensor, sketch: torch.Tensor, vector: torch.Tensor) -> torch.Tensor:
        """``depth`` (B, context + 1, H, W) metres, oldest first; ``sketch`` (B, 3, S, S) uint8; ``vector``
        (B, ``vector_width``)."""
        b, frames = depth.shape[:2]
        tokens = self.frame_tokens(depth.reshape(b * frames, *depth.shape[2:])).reshape(b, frames, -1)
        return self.from_tokens(tokens, depth[:, -1], sketch, vector)

    def frame_tokens(self, depth: torch.Tensor) -> torch.Tensor:
        """(N, token_dim): one token per depth frame (N, H, W), metres. Apart from ``from_tokens`` so that the agent
        computes a frame's token once, when the frame arrives, and keeps it for the steps it stays in the context."""
        return self.frame((depth / self.config.max_depth)[:, None])

    def from_tokens(
        self, tokens: torch.Tensor, current: torch.Tensor, sketch: torch.Tensor, vector: torch.Tensor
    ) -> torch.Tensor:
        """The condition from the frames' ``tokens`` (B, context + 1, token_dim), oldest first, and the current
        frame ``current`` (B, H, W) metres; ``sketch`` and ``vector`` as in ``forward``."""
        c = self.config
        scaled = F.interpolate((current / c.max_depth)[:, None], size=(c.sketch_size, c.sketch_size), mode="nearest")
        sketch_token = self.sketch(torch.cat([sketch.float() / 255.0, scaled], dim=1))
        all_tokens = torch.cat([tokens, sketch_token[:, None], self.vector(vector)[:, None]], dim=1) + self.position
        return self.fuse(all_tokens).mean(dim=1)


class StepEmbedding(nn.Module):
    """The diffusion step as sinusoids of geometric frequencies, (B,) -> (B, dim)."""

    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, step: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freq = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / (half - 1))
        angle = step.float()[:, None] * freq[None]
        return torch.cat([angle.sin(), angle.cos()], dim=1)


class ConvBlock(nn.Module):
    """Conv1d, GroupNorm, Mish."""

    def __init__(self, cin: int, cout: int, kernel: int):
        super().__init__()
        self.net = nn.Sequential(nn.Conv1d(cin, cout, kernel, padding=kernel // 2), nn.GroupNorm(8, cout), nn.Mish())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class FiLMResidual(nn.Module):
    """Two conv blocks; the condition scales and shifts the first one's output per channel (FiLM)."""

    def __init__(self, cin: int, cout: int, cond_dim: int, kernel: int):
        super().__init__()
        self.first = ConvBlock(cin, cout, kernel)
        self.second = ConvBlock(cout, cout, kernel)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * cout))
        self.skip = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return self.modulated(x, self.film(cond))

    def film_linear(self) -> nn.Linear:
        """The FiLM's linear layer (also inside the row-by-row wrapper of ``FloDiffNet.make_rowwise``)."""
        layer = self.film[1]
        return layer.linear if isinstance(layer, RowGemm) else layer

    def modulated(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        """The block with its FiLM output ``film`` (B, 2 * cout) given: scales, then shifts."""
        scale, shift = film[:, :, None].chunk(2, dim=1)
        h = self.first(x) * (1 + scale) + shift
        return self.second(h) + self.skip(x)


class ConditionalUNet1D(nn.Module):
    """Noise prediction over (B, 2, horizon) waypoints, FiLM-conditioned on (condition, diffusion step)."""

    def __init__(self, config: FloDiffConfig):
        super().__init__()
        c = config
        dims = (2, *c.unet_dims)
        cond_dim = c.token_dim + c.step_dim
        wide = 4 * c.step_dim
        self.step = nn.Sequential(
            StepEmbedding(c.step_dim), nn.Linear(c.step_dim, wide), nn.Mish(), nn.Linear(wide, c.step_dim)
        )
        levels = list(zip(dims[:-1], dims[1:]))
        n = c.unet_blocks
        self.down = nn.ModuleList()
        for i, (cin, cout) in enumerate(levels):
            blocks = [FiLMResidual(cin if j == 0 else cout, cout, cond_dim, c.kernel_size) for j in range(n)]
            resample = nn.Identity() if i == len(levels) - 1 else nn.Conv1d(cout, cout, 3, stride=2, padding=1)
            self.down.append(nn.ModuleList([nn.ModuleList(blocks), resample]))
        width = dims[-1]
        self.mid = nn.ModuleList([FiLMResidual(width, width, cond_dim, c.kernel_size) for _ in range(n)])
        self.up = nn.ModuleList()
        for cin, cout in reversed(levels[1:]):
            blocks = [FiLMResidual(2 * cout if j == 0 else cin, cin, cond_dim, c.kernel_size) for j in range(n)]
            self.up.append(nn.ModuleList([nn.ModuleList(blocks), nn.ConvTranspose1d(cin, cin, 4, stride=2, padding=1)]))
        self.out = nn.Sequential(ConvBlock(dims[1], dims[1], c.kernel_size), nn.Conv1d(dims[1], 2, 1))

    def forward(self, sample: torch.Tensor, step: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        """``sample`` (B, horizon, 2); ``step`` (B,); ``condition`` (B, token_dim) -> (B, horizon, 2)."""
        cond = torch.cat([condition, self.step(step)], dim=1)
        return self.denoise(sample, tuple(block.film(cond) for block in self.film_blocks()))

    def film_blocks(self) -> list[FiLMResidual]:
        """The FiLM blocks in the order ``denoise`` runs them."""
        order = [block for blocks, _ in self.down for block in blocks] + list(self.mid)
        return order + [block for blocks, _ in self.up for block in blocks]

    def denoise(self, sample: torch.Tensor, films: tuple[torch.Tensor, ...]) -> torch.Tensor:
        """``forward`` with each FiLM block's output given (``film_blocks``' order): (B, horizon, 2)."""
        films = iter(films)
        x = sample.transpose(1, 2)
        skips = []
        for blocks, downsample in self.down:
            for block in blocks:
                x = block.modulated(x, next(films))
            skips.append(x)
            x = downsample(x)
        for block in self.mid:
            x = block.modulated(x, next(films))
        for blocks, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            for block in blocks:
                x = block.modulated(x, next(films))
            x = upsample(x)
        return self.out(x).transpose(1, 2)

    def condition_films(self, condition: torch.Tensor) -> list[torch.Tensor]:
        """Each FiLM block's output (B, 2 * cout) less its diffusion-step part and bias (``step_films``): a
        FiLM layer is linear after its elementwise Mish, so the condition's part is computed once per plan, not
        once per denoising step. Row by row as a batch of one (``rowwise.row_gemm``)."""
        mish = F.mish(condition)
        width = condition.shape[1]
        return [row_gemm(mish, block.film_linear().weight[:, :width], None) for block in self.film_blocks()]

    def step_films(self, step: int, token_dim: int) -> list[torch.Tensor]:
        """Each FiLM block's diffusion-step part plus its bias (1, 2 * cout), for ``step``: the same for every plan
        (the agent keeps them)."""
        mish = F.mish(self.step(torch.tensor([step])))
        layers = [block.film_linear() for block in self.film_blocks()]
        return [F.linear(mish, layer.weight[:, token_dim:], layer.bias) for layer in layers]


class FloDiffNet(nn.Module):
    """The three parts FloDiff trains jointly."""

    def __init__(self, config: FloDiffConfig):
        super().__init__()
        self.config = config
        self.encoder = ConditionEncoder(config)
        self.noise = ConditionalUNet1D(config)
        self.distance = nn.Sequential(
            nn.Linear(config.token_dim, config.token_dim // 2), nn.ReLU(), nn.Linear(config.token_dim // 2, 1)
        )

    def condition(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The condition of a batch: ``depth`` (B, context + 1, H, W), ``sketch``, ``pose`` and the markers
        (``sketch_start``, ``sketch_goal`` and, with ``heading_input`` only, ``sketch_heading``)."""
        return self.encoder(batch["depth"], batch["sketch"], self._vector(batch))

    def condition_from_tokens(self, tokens: torch.Tensor, batch: dict[str, torch.Tensor], from_tokens=None):
        """The same from the frames' tokens (B, context + 1, token_dim; ``ConditionEncoder.frame_tokens``), with
        ``batch["depth"]`` the current frame alone (B, H, W): the agent keeps each frame's token.

        ``from_tokens`` stands in for ``self.encoder.from_tokens`` (traced copies, in the agent)."""
        from_tokens = self.encoder.from_tokens if from_tokens is None else from_tokens
        return from_tokens(tokens, batch["depth"], batch["sketch"], self._vector(batch))

    def _vector(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        c = self.config
        heading = None
        if c.heading_input:
            if "sketch_heading" not in batch:
                raise ValueError("this FloDiff reads the start heading (heading_input, task v1) and the observation "
                                 "has no sketch_heading: play it under --task-version 1")  # fmt: skip
            heading = batch["sketch_heading"]
        return condition_vector(batch["pose"], batch["sketch_start"], batch["sketch_goal"], heading, c.pose_scale)

    def make_rowwise(self) -> FloDiffNet:
        """This net with the layers of its sketch CNN, pose-and-markers MLP, U-Net and distance head swapped in place
        for ones that give a row the same bits at any batch size (``skena_baselines.rowwise``: ``rowwise`` for the
        linear layers and the sketch CNN, ``onednn`` for the U-Net's convolutions, at batch 1 too): for the agent,
        which steps episodes batched and must act in each as it would alone. The frame CNN keeps its
        batched layers: it is called on ``context + 1`` frames or more, which round alike at any number (a frame's
        token is what it was in the step's batch of context + 1 frames). Training keeps them all. Returns the net."""
        onednn(self.noise)
        for part in (self.encoder.sketch, self.encoder.vector, self.noise, self.distance):
            rowwise(part)
        return self

    def predict_distance(self, condition: torch.Tensor) -> torch.Tensor:
        """(B,) metres to the goal."""
        return self.distance(condition)[:, 0]

    @torch.no_grad()
    def sample(
        self,
        condition: torch.Tensor,
        noise_scheduler,
        generator: torch.Generator | list[torch.Generator] | None = None,
        denoise=None,
        step_films: dict[int, list[torch.Tensor]] | None = None,
    ) -> torch.Tensor:
        """Waypoints (B, horizon, 2) in metres (agent frame) by running the reverse diffusion from Gaussian noise.

        ``generator``: a ``torch.Generator`` for the whole batch, or a list of one per row, each of which then draws
        exactly what it would draw for that row alone (the agent's batched re-plans, one episode a row).
        The U-Net runs as ``ConditionalUNet1D.denoise`` with its FiLM outputs split in two: the condition's part
        computed once for the plan, the diffusion step's part kept in ``step_films`` (step -> parts; pass a dict
        to keep them across plans): ``self.noise``'s function, rounded in another order. ``denoise`` stands in for
        ``self.noise.denoise`` (the agent passes traced copies, the same function at half the Python overhead).
        """
        c = self.config
        denoise = self.noise.denoise if denoise is None else denoise
        step_films = {} if step_films is None else step_films
        b = condition.shape[0]
        if isinstance(generator, list):
            x = torch.cat([torch.randn(1, c.horizon, 2, generator=g) for g in generator])
        else:
            x = torch.randn(b, c.horizon, 2, generator=generator)
        parts = self.noise.condition_films(condition)
        noise_scheduler.set_timesteps(c.diffusion_steps)
        for t in noise_scheduler.timesteps:
            step = int(t)
            if step not in step_films:
                step_films[step] = self.noise.step_films(step, c.token_dim)
            films = tuple(part + constant for part, constant in zip(parts, step_films[step]))
            eps = denoise(x, films)
            x = noise_scheduler.step(eps, t, x, generator=generator).prev_sample  # a list: one draw per row
        return x * c.waypoint_scale
