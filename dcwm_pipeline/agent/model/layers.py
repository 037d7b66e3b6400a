"""Building blocks: Linear→LayerNorm→Mish MLPs and a batched ensemble of them (the critic heads)."""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn


def _tanh_softplus(x: torch.Tensor) -> torch.Tensor:
    """tanh(softplus(x)) = n / (n + 2) with n = eˣ(eˣ + 2), in place on fresh tensors (x clamped at 20, where it is
    1)."""
    e = x.clamp(max=20.0).exp_()
    n = (e + 2).mul_(e)
    return n.div_(n + 2)


class _MishFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x: torch.Tensor) -> torch.Tensor:
        t = _tanh_softplus(x)
        ctx.save_for_backward(x, t)
        return x * t

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:
        x, t = ctx.saved_tensors  # d/dx x·t(x) = t + x·(1 − t²)·σ(x)
        return t.square().neg_().add_(1).mul_(torch.sigmoid(x)).mul_(x).add_(t).mul_(grad)


def mish(x: torch.Tensor) -> torch.Tensor:
    """Mish, x·tanh(softplus(x)). On the CPU torch's own kernel is 2–3.5× slower than this arithmetic (it was 37 % of
    a `small` plan); elsewhere torch's."""
    if x.device.type != "cpu":
        return F.mish(x)
    if torch.is_grad_enabled() and x.requires_grad:
        return _MishFunction.apply(x)
    return _tanh_softplus(x).mul_(x)


class Mish(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return mish(x)


class Linear(nn.Linear):
    """nn.Linear that also runs with lower-precision weights (the planner's bf16 twin, `WorldModel.planning_model`):
    the input is cast to the weights' dtype and the output back to the input's."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dtype == self.weight.dtype:
            return F.linear(x, self.weight, self.bias)
        return F.linear(x.to(self.weight.dtype), self.weight, self.bias).to(x.dtype)


def mlp(in_dim: int, hidden: list[int], out_dim: int) -> nn.Sequential:
    """Linear→LayerNorm→Mish for each hidden layer, then a plain Linear."""
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [Linear(in_dim, width), nn.LayerNorm(width), Mish()]
        in_dim = width
    layers.append(Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


class EnsembleLinear(nn.Module):
    """E independent linear layers applied in one batched matmul: x [E, B, in] → [E, B, out] (weights may be bf16, as
    `Linear`'s)."""

    def __init__(self, num: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        bound = 1 / math.sqrt(in_dim)
        self.weight = nn.Parameter(torch.empty(num, in_dim, out_dim).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(num, 1, out_dim).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor, heads: torch.Tensor | None = None) -> torch.Tensor:
        w, b = (self.weight, self.bias) if heads is None else (self.weight[heads], self.bias[heads])
        if x.dtype == w.dtype:
            return torch.baddbmm(b, x, w)
        return torch.baddbmm(b, x.to(w.dtype), w).to(x.dtype)  # lower-precision weights: as `Linear`


class EnsembleMLP(nn.Module):
    """An ensemble of `mlp`s with per-member LayerNorm; `heads` evaluates only a subset (planning uses 2 of 5)."""

    def __init__(self, num: int, in_dim: int, hidden: list[int], out_dim: int) -> None:
        super().__init__()
        self.num = num
        dims = [in_dim, *hidden]
        self.linears = nn.ModuleList(EnsembleLinear(num, a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.norm_weight = nn.ParameterList(nn.Parameter(torch.ones(num, 1, w)) for w in hidden)
        self.norm_bias = nn.ParameterList(nn.Parameter(torch.zeros(num, 1, w)) for w in hidden)
        self.out = EnsembleLinear(num, dims[-1], out_dim)

    def forward(self, x: torch.Tensor, heads: torch.Tensor | None = None) -> torch.Tensor:
        """x [B, in] → [E, B, out] (E = len(heads) when given).

        heads [G, k]: the rows of x are G equal groups (a batched plan's environments), group g through its own k
        heads → [k, B, out].
        """
        if heads is not None and heads.dim() == 2:
            G, k = heads.shape
            grouped = x.view(G, -1, x.shape[-1]).repeat_interleave(k, 0)  # [G·k, B/G, in]: each group once per head
            out = self._layers(grouped, heads.flatten())
            return out.view(G, k, -1, out.shape[-1]).transpose(0, 1).reshape(k, x.shape[0], out.shape[-1])
        n = self.num if heads is None else len(heads)
        return self._layers(x.unsqueeze(0).expand(n, *x.shape), heads)

    def _layers(self, h: torch.Tensor, heads: torch.Tensor | None) -> torch.Tensor:
        for i, linear in enumerate(self.linears):
            w, b = self.norm_weight[i], self.norm_bias[i]
            if heads is not None:
                w, b = w[heads], b[heads]
            h = linear(h, heads)
            h = mish(F.layer_norm(h, h.shape[-1:]) * w + b)
        return self.out(h, heads)
