"""Layers that compute a batch row by row as a batch of one would, bit for bit: how the agents play episodes batched.

An agent that plays K episodes at once must act in each as it would alone, and on a CPU the same layer rounds
differently at batch 1 and at batch K (measured with torch 2.13, MKL and oneDNN on this project's machine):

- a linear layer on one row goes through MKL's matrix-vector path (one to three rows round alike), on four rows or
  more through its matrix-matrix kernel, which sums in another order: the last bits of many outputs differ;
- a 3 x 3 convolution on one small image, and every 1-D convolution of FloDiff's U-Net, runs ATen's own kernel
  (``Slow2d``, ``SlowTranspose2d``) at batch 1 but oneDNN's at batch 2 or more;
- a recurrent state carries such a difference on to every later step.

Played batched with the layers as they are, an episode's DAGP goals and FloDiff distances came out up to 1e-6 m and
1e-5 m off their values alone (no action changed in 10,000 steps, but nothing rules it out near a threshold).
``rowwise(module)`` swaps, in place, each linear layer and GRU of ``module`` for a loop over the rows, each the very
call a batch of one makes (the same bits by construction; the batch still saves Python's and PyTorch's per-call
time, not MKL's reuse of the weights across rows), and each convolution for the kernel a batch of one selects, run
on the whole batch (``Slow2d`` and ``SlowTranspose2d`` compute image after image; oneDNN, which a batch of one
already uses for the larger kernels, gives an image the same bits at any batch size). The other layers stay batched:
elementwise ones, normalisations per row, attention (which at batch one already multiplies a row per token, 81 or 6,
where MKL sums every row alike at any batch) and the models' own small products. ``tests/test_batched_agents.py``
checks the bits at up to 16 rows.
"""

from __future__ import annotations

import torch
from torch import nn

_ATTENTION = (nn.MultiheadAttention, nn.TransformerEncoderLayer, nn.TransformerEncoder)
"""Layers left as they stand, inner linear layers included (their fused kernels read the weights directly)."""


class PerRow(nn.Module):
    """``module`` called on one row at a time along ``dim`` (of every tensor argument), the outputs concatenated."""

    def __init__(self, module: nn.Module, dim: int = 0):
        super().__init__()
        self.module = module
        self.dim = dim

    def forward(self, *inputs: torch.Tensor):
        n = inputs[0].shape[self.dim]
        if n == 1:
            return self.module(*inputs)
        rows = [self.module(*(x.narrow(self.dim, i, 1) for x in inputs)) for i in range(n)]
        if isinstance(rows[0], tuple):
            return tuple(torch.cat(parts, dim=self.dim) for parts in zip(*rows))
        return torch.cat(rows, dim=self.dim)


class BatchOneKernel(nn.Module):
    """A convolution run on the whole batch with the kernel ATen selects for a batch of one (see the module)."""

    def __init__(self, conv: nn.Conv1d | nn.Conv2d | nn.ConvTranspose1d):
        super().__init__()
        self.conv = conv
        self._backends: dict[tuple[int, ...], torch._C._ConvBackend] = {}

    def _backend(self, x: torch.Tensor) -> torch._C._ConvBackend:
        shape = tuple(x.shape[1:])
        if shape not in self._backends:
            c = self.conv
            transposed = isinstance(c, nn.ConvTranspose1d)
            output_padding = list(c.output_padding) if transposed else [0] * len(c.stride)
            self._backends[shape] = torch._C._select_conv_backend(
                x[:1], c.weight, c.bias, list(c.stride), list(c.padding), list(c.dilation), transposed,
                output_padding, c.groups, None,
            )  # fmt: skip
        return self._backends[shape]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if len(x) == 1 or self._backend(x) == torch._C._ConvBackend.Mkldnn:
            return self.conv(x)
        backend = self._backend(x)
        c = self.conv
        one_d = x.dim() == 3
        x4, w4 = (x[:, :, None], c.weight[:, :, None]) if one_d else (x, c.weight)
        pad = (0, *c.padding) if one_d else tuple(c.padding)
        stride = (1, *c.stride) if one_d else tuple(c.stride)
        kernel = tuple(w4.shape[2:])
        if backend == torch._C._ConvBackend.Slow2d:
            out = torch.ops.aten.thnn_conv2d(x4.contiguous(), w4, kernel, c.bias, stride, pad)
        elif backend == torch._C._ConvBackend.SlowTranspose2d:
            output_padding = (0, *c.output_padding) if one_d else tuple(c.output_padding)
            dilation = (1, *c.dilation) if one_d else tuple(c.dilation)
            out = torch.ops.aten.slow_conv_transpose2d(
                x4.contiguous(), w4, kernel, c.bias, stride, pad, output_padding, dilation
            )
        else:  # a kernel the agents' networks do not meet: row by row
            return torch.cat([c(x[i : i + 1]) for i in range(len(x))])
        return out[:, :, 0] if one_d else out


def rowwise(module: nn.Module, dim: int = 0) -> nn.Module:
    """``module`` with its linear layers, GRUs and convolutions swapped in place as the module docstring says;
    ``dim`` is the batch dimension of its linear layers' and GRUs' inputs. Returns ``module``. The swapped layers
    keep their parameters, under names one level deeper in ``state_dict``: load the weights first."""
    for name, child in module.named_children():
        if isinstance(child, _ATTENTION):
            continue
        if isinstance(child, (nn.Linear, nn.GRU)):
            setattr(module, name, PerRow(child, dim))
        elif isinstance(child, (nn.Conv1d, nn.Conv2d, nn.ConvTranspose1d)):
            setattr(module, name, BatchOneKernel(child))
        else:
            rowwise(child, dim)
    return module
