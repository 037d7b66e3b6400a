"""Finite Scalar Quantization (Mentzer et al., 2023): a fixed grid codebook, no codebook or commitment loss.

Each of the b channels is squashed into (-L/2, L/2), rounded to one of L integer levels with a
straight-through gradient, and rescaled to [-1, 1]. A latent position therefore takes one of
|C| = ∏ L codes; `codebook` lists them in index order (mixed radix, first channel fastest).
"""

from __future__ import annotations

import itertools

import torch
from torch import nn


class FSQ(nn.Module):
    def __init__(self, levels: tuple[int, ...] | list[int], eps: float = 1e-3) -> None:
        super().__init__()
        levels_t = torch.tensor(list(levels), dtype=torch.float32)
        self.register_buffer("levels", levels_t, persistent=False)
        self.register_buffer("half_width", torch.floor(levels_t / 2), persistent=False)
        basis = torch.cumprod(torch.tensor([1, *list(levels)[:-1]], dtype=torch.long), 0)
        self.register_buffer("basis", basis, persistent=False)
        self.eps = eps
        grid = [list(range(int(level))) for level in levels]
        # itertools.product varies the last channel fastest; reverse so channel 0 is the fastest digit.
        digits = torch.tensor([combo[::-1] for combo in itertools.product(*grid[::-1])], dtype=torch.float32)
        self.register_buffer("codebook", (digits - self.half_width) / self.half_width, persistent=False)

    @property
    def num_codes(self) -> int:
        return int(self.codebook.shape[0])

    def bound(self, z: torch.Tensor) -> torch.Tensor:
        """Squash each channel into (-(L-1)/2, (L-1)/2), shifted for even L so rounding hits L levels."""
        half_l = (self.levels - 1) * (1 - self.eps) / 2
        offset = torch.where(self.levels % 2 == 0, 0.5, 0.0)
        shift = torch.atanh(offset / half_l)
        return torch.tanh(z + shift) * half_l - offset

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """z [..., b] → codes [..., b] on the grid in [-1, 1]; gradients pass straight through the rounding."""
        bounded = self.bound(z)
        rounded = bounded + (torch.round(bounded) - bounded).detach()
        return rounded / self.half_width

    def codes_to_indices(self, codes: torch.Tensor) -> torch.Tensor:
        digits = torch.round(codes * self.half_width + self.half_width).long()
        return (digits * self.basis).sum(-1)

    def indices_to_codes(self, indices: torch.Tensor) -> torch.Tensor:
        return self.codebook[indices]
