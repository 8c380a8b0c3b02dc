"""Network pieces that need torch and nothing else: the image encoder of the SB3 extractor and of the baselines.

A model loads with torch alone: ``skena_bench.sb3`` (which needs stable-baselines3) imports from here, never the
other way round. The name follows stable-baselines3's ``common/torch_layers.py``, where ``NatureCNN`` lives.
"""

from __future__ import annotations

import torch
from torch import nn

MIN_IMAGE_SIZE = 36
"""The smallest ``size`` that ``small_cnn``'s three convolutions can take."""


def small_cnn(channels: int, size: int, features: int) -> nn.Sequential:
    """A NatureCNN-shaped stack for (B, channels, size, size) inputs, with a quarter of its widths; (B, features)."""
    convs = nn.Sequential(
        nn.Conv2d(channels, 16, kernel_size=8, stride=4),
        nn.ReLU(),
        nn.Conv2d(16, 32, kernel_size=4, stride=2),
        nn.ReLU(),
        nn.Conv2d(32, 32, kernel_size=3, stride=1),
        nn.ReLU(),
        nn.Flatten(),
    )
    with torch.no_grad():
        flat = convs(torch.zeros(1, channels, size, size)).shape[1]
    return nn.Sequential(convs, nn.Linear(flat, features), nn.ReLU())
