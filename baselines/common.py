"""What SkeNavigator's and FloDiff's networks share: the sketch's start-frame geometry and a parameter count.

Both models read the sketch's markers in the start arrow's axes; neither imports the other's model file. The image
encoder they share, ``small_cnn``, is ``skena_bench.torch_layers``' (torch only, no stable-baselines3).
"""

from __future__ import annotations

import torch
from torch import nn


def rotate(vectors: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """(..., 2) vectors turned counter-clockwise by ``angle`` (broadcast over the leading dimensions)."""
    c, s = torch.cos(angle), torch.sin(angle)
    x, y = vectors[..., 0], vectors[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y], dim=-1)


def sketch_to_start_frame(points: torch.Tensor, start: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
    """Sketch points (B, ..., 2) in image coordinates (0..1, y down) relative to the start marker, in the start
    frame's axes (x along the start heading, y to its left), in sketch units (the sketch's scale is unknown)."""
    shape = (start.shape[0],) + (1,) * (points.dim() - 2) + (2,)
    d = points - start.reshape(shape)
    up = torch.stack([d[..., 0], -d[..., 1]], dim=-1)  # y up, as the heading is measured (as displayed)
    return rotate(up, -heading.reshape(shape[:-1]))


def sketch_relative_to_start(points: torch.Tensor, start: torch.Tensor) -> torch.Tensor:
    """Sketch points (B, ..., 2) in image coordinates (0..1, y down) relative to the start marker, still in the
    image's axes (x right, y down), in sketch units: what a model that is not told the start heading (task v2) can
    know; ``sketch_to_start_frame`` turns them by the heading instead."""
    shape = (start.shape[0],) + (1,) * (points.dim() - 2) + (2,)
    return points - start.reshape(shape)


def parameter_count(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
