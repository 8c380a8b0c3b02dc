"""Layers that compute a batch row by row as a batch of one would, bit for bit: how the agents play episodes batched.

An agent that plays K episodes at once must act in each as it would alone, and on a CPU the same layer rounds
differently at batch 1 and at batch K (measured with torch 2.13, MKL and oneDNN on this project's machine):

- a linear layer on one row goes through one MKL product of a single column, on K rows through one product of K
  columns, which MKL blocks and sums in another order (at 2 and 3 rows already): the last bits of many outputs differ;
- a 3 x 3 convolution on one small image, and every 1-D convolution of FloDiff's U-Net, runs ATen's own kernel
  (``Slow2d``, ``SlowTranspose2d``) at batch 1 but oneDNN's at batch 2 or more;
- a recurrent state carries such a difference on to every later step.

Played batched with the layers as they are, an episode's DAGP goals and FloDiff distances came out up to 1e-6 m and
1e-5 m off their values alone (no action changed in 10,000 steps, but nothing rules it out near a threshold).
``rowwise(module)`` swaps, in place:

- each linear layer for ``RowGemm``: one batched matrix product whose every matrix is a row's own product, the very
  MKL call a batch of one makes (ATen's ``baddbmm`` runs one such call per matrix; for a shape where a probe shows
  otherwise, the rows are looped); the batch saves Python's and PyTorch's per-call time, not MKL's reuse of the
  weights across rows;
- each GRU for ``PerRow``, a loop over the rows;
- each convolution for the kernel a batch of one selects, run on the whole batch (``Slow2d`` and ``SlowTranspose2d``
  compute image after image; oneDNN, which a batch of one already uses for the larger kernels, gives an image the
  same bits at any batch size).

``onednn(module)`` instead moves every convolution of ``module`` to oneDNN, at batch 1 too (a transposed one as the
convolution of its zero-stuffed input): the same bits at any batch size, at a third of ``Slow2d``'s time for 16
images (FloDiff's U-Net, whose small 1-D convolutions are most of its time), though slower for one. The other layers
stay batched: elementwise ones, normalisations per row, attention (which at batch one already multiplies a row per
token, 81 or 6, where MKL sums every row alike at any batch) and the models' own small products.
``tests/test_batched_agents.py`` checks the bits at up to 16 rows.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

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


_ONE_CALL: dict[tuple, bool] = {}
"""Per (rows a matrix, in, out, bias): whether one ``baddbmm`` gives every row the bits of its own product."""


def _one_call_is_exact(rows: int, weight: torch.Tensor, bias: torch.Tensor | None) -> bool:
    """Whether ``baddbmm`` runs each matrix of this shape through the call a batch of one makes: checked once per
    shape on a random probe of 4 rows (the choice of kernel depends on the shape, not the values; where it differs,
    most outputs of a random probe differ). ATen sums small matrices by hand, and MKL takes a one-column product its
    own way (a layer of one output, on many tokens): the rows are then looped."""
    key = (rows, *weight.shape, bias is not None)
    if key not in _ONE_CALL:
        generator = torch.Generator().manual_seed(0)
        probe = torch.randn(4, rows, weight.shape[1], generator=generator)
        alone = torch.cat([F.linear(probe[i : i + 1], weight, bias) for i in range(4)])
        _ONE_CALL[key] = bool(torch.equal(_baddbmm(probe, weight, bias), alone))
    return _ONE_CALL[key]


def _baddbmm(rows: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    n, m = rows.shape[:2]
    start = rows.new_zeros(()) if bias is None else bias
    return torch.baddbmm(start.expand(n, m, weight.shape[0]), rows, weight.t().expand(n, -1, -1))


def row_gemm(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """``F.linear(x, weight, bias)`` with each row of ``x`` (dimension 0) computed by the MKL call a batch of one
    makes: see ``RowGemm``."""
    n = x.shape[0]
    if n == 1:
        return F.linear(x, weight, bias)
    rows = x.reshape(n, -1, x.shape[-1])
    if not _one_call_is_exact(rows.shape[1], weight, bias):  # under a trace, the probe is dead code, dropped
        return torch.cat([F.linear(x[i : i + 1], weight, bias) for i in range(n)])
    return _baddbmm(rows, weight, bias).reshape(*x.shape[:-1], weight.shape[0])


class RowGemm(nn.Module):
    """A linear layer whose every row (dimension 0) is the product a batch of one computes, in one call (the
    module docstring)."""

    def __init__(self, linear: nn.Linear):
        super().__init__()
        self.linear = linear

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return row_gemm(x, self.linear.weight, self.linear.bias)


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


class OneDnnConv(nn.Module):
    """A 1-D convolution, plain or transposed, through oneDNN at every batch size: the same bits for an image at
    any batch size (the module docstring). A transposed one is computed as the convolution of its input with
    ``stride - 1`` zeros between samples, by the flipped kernel: the same function, rounded in its own order."""

    def __init__(self, conv: nn.Conv1d | nn.ConvTranspose1d):
        super().__init__()
        if conv.groups != 1 or conv.dilation != (1,) or conv.padding_mode != "zeros":
            raise ValueError(f"OneDnnConv takes plain 1-D convolutions, not {conv}")
        self.conv = conv
        self.transposed = isinstance(conv, nn.ConvTranspose1d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c = self.conv
        if not self.transposed:
            weight, padding, stride = c.weight, c.padding[0], c.stride[0]
        else:  # zero-stuffed input, flipped kernel with in and out swapped
            s, k = c.stride[0], c.kernel_size[0]
            length = (x.shape[2] - 1) * s + 1 + c.output_padding[0]
            stuffed = x.new_zeros(x.shape[0], x.shape[1], length)
            stuffed[:, :, : (x.shape[2] - 1) * s + 1 : s] = x
            x, weight, padding, stride = stuffed, c.weight.flip(-1).transpose(0, 1), k - 1 - c.padding[0], 1
        out = torch.ops.aten.mkldnn_convolution(
            x[:, :, None].contiguous(), weight[:, :, None].contiguous(), c.bias, [0, padding], [1, stride], [1, 1], 1
        )
        return out[:, :, 0]


def onednn(module: nn.Module) -> nn.Module:
    """``module`` with every 1-D convolution (plain or transposed) swapped in place for ``OneDnnConv``, at the
    module docstring's terms. Returns ``module``; without oneDNN (a torch built without it) returns it unchanged,
    the bits then depending on the batch size."""
    if not torch.backends.mkldnn.is_available():
        return module
    for name, child in module.named_children():
        if isinstance(child, (nn.Conv1d, nn.ConvTranspose1d)):
            setattr(module, name, OneDnnConv(child))
        else:
            onednn(child)
    return module


def rowwise(module: nn.Module, dim: int = 0) -> nn.Module:
    """``module`` with its linear layers, GRUs and convolutions swapped in place as the module docstring says;
    ``dim`` is the batch dimension of its linear layers' and GRUs' inputs. Returns ``module``. The swapped layers
    keep their parameters, under names one level deeper in ``state_dict``: load the weights first."""
    for name, child in module.named_children():
        if isinstance(child, (*_ATTENTION, PerRow, RowGemm, BatchOneKernel, OneDnnConv)):
            continue
        if isinstance(child, nn.Linear):
            setattr(module, name, RowGemm(child) if dim == 0 else PerRow(child, dim))
        elif isinstance(child, nn.GRU):
            setattr(module, name, PerRow(child, dim))
        elif isinstance(child, (nn.Conv1d, nn.Conv2d, nn.ConvTranspose1d)):
            setattr(module, name, BatchOneKernel(child))
        else:
            rowwise(child, dim)
    return module
