"""A 1-D conditional UNet over the action horizon with FiLM conditioning (after Chi et al., Diffusion Policy's
ConditionalUnet1D): small residual blocks whose channels are scaled and shifted by the diffusion step's
embedding concatenated with the observation features."""

from __future__ import annotations

import copy
import itertools
import math

import torch
import torch.nn.functional as F
from torch import nn


class SinusoidalEmbedding(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(torch.arange(half, device=t.device) * (-math.log(10000.0) / (half - 1)))
        args = t.float()[:, None] * freqs[None]
        return torch.cat([args.sin(), args.cos()], dim=-1)


class Im2colConv1d(nn.Module):
    """A Conv1d (zero padding, no dilation or groups) as one matrix product over every window of the batch. On a
    CPU torch runs a Conv1d at these sizes (batch 1, a horizon of 16 or less) by im2col and a product per sample,
    at 2-4x the cost of the product alone; here the windows of the whole batch go into one `addmm`."""

    def __init__(self, conv: nn.Conv1d) -> None:
        super().__init__()
        if conv.dilation != (1,) or conv.groups != 1 or conv.padding_mode != "zeros" or isinstance(conv.padding, str):
            raise ValueError("only zero-padded Conv1d without dilation or groups")
        self.kernel, self.stride, self.padding = conv.kernel_size[0], conv.stride[0], conv.padding[0]
        out_channels = conv.out_channels
        self.weight = nn.Parameter(conv.weight.detach().reshape(out_channels, -1).t().contiguous(), False)
        self.bias = nn.Parameter(conv.bias.detach() if conv.bias is not None else torch.zeros(out_channels), False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C_in, L) -> (B, C_out, L_out), as the Conv1d it was made from."""
        windows = F.pad(x, (self.padding, self.padding)).unfold(2, self.kernel, self.stride)  # (B, C_in, L_out, k)
        b, _, length, _ = windows.shape
        rows = windows.transpose(1, 2).reshape(b * length, -1)  # each window's (C_in, k), as the weight's columns
        return torch.addmm(self.bias, rows, self.weight).view(b, length, -1).transpose(1, 2)


def with_im2col_convs(module: nn.Module) -> nn.Module:
    """A copy of `module` with each Conv1d replaced by its Im2colConv1d, for inference (the original trains)."""
    module = copy.deepcopy(module)
    for parent in list(module.modules()):
        for name, child in parent.named_children():
            if isinstance(child, nn.Conv1d):
                setattr(parent, name, Im2colConv1d(child))
    return module


class ConvBlock(nn.Module):
    """Conv1d, GroupNorm, Mish."""

    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int = 8) -> None:
        super().__init__()
        self.block = nn.Sequential(nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2),
                                   nn.GroupNorm(min(groups, c_out), c_out), nn.Mish())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class FiLMResidualBlock(nn.Module):
    """Two conv blocks; the condition scales and shifts every channel between them (FiLM)."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int) -> None:
        super().__init__()
        self.first, self.second = ConvBlock(c_in, c_out, kernel), ConvBlock(c_out, c_out, kernel)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        """`film`: this block's (B, 2 c_out) scales and shifts, `self.film` of the condition."""
        scale, shift = film[..., None].chunk(2, dim=1)
        h = self.first(x) * scale + shift
        return self.second(h) + self.skip(x)


class Level(nn.Module):
    """Two FiLM residual blocks at one resolution, then a change of resolution (or none)."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int, resample: nn.Module) -> None:
        super().__init__()
        self.first = FiLMResidualBlock(c_in, c_out, cond_dim, kernel)
        self.second = FiLMResidualBlock(c_out, c_out, cond_dim, kernel)
        self.resample = resample

    def blocks(self, x: torch.Tensor, films: list[torch.Tensor]) -> torch.Tensor:
        """The two blocks, with their modulations (`films`: two, in order)."""
        return self.second(self.first(x, films[0]), films[1])


class ConditionalUnet1D(nn.Module):
    """(B, horizon, action_dim) noisy actions, diffusion steps (B,), condition (B, cond_dim) -> (B, horizon,
    action_dim)."""

    def __init__(self, action_dim: int, cond_dim: int, down_dims: tuple[int, ...] = (64, 128, 256),
                 kernel: int = 5, step_features: int = 64) -> None:
        super().__init__()
        self.step_embedding = nn.Sequential(SinusoidalEmbedding(step_features),
                                            nn.Linear(step_features, 4 * step_features), nn.Mish(),
                                            nn.Linear(4 * step_features, step_features))
        c = step_features + cond_dim
        dims = [action_dim, *down_dims]
        self.down = nn.ModuleList([
            Level(a, b, c, kernel, nn.Identity() if k == len(down_dims) - 1 else nn.Conv1d(b, b, 3, 2, padding=1))
            for k, (a, b) in enumerate(itertools.pairwise(dims))])
        self.mid = Level(down_dims[-1], down_dims[-1], c, kernel, nn.Identity())
        self.up = nn.ModuleList([  # back up through each downsampling, with the skip of its resolution
            Level(2 * b, a, c, kernel, nn.ConvTranspose1d(a, a, 4, stride=2, padding=1))
            for a, b in reversed(list(itertools.pairwise(down_dims)))])
        self.out = nn.Sequential(ConvBlock(down_dims[0], down_dims[0], kernel), nn.Conv1d(down_dims[0], action_dim, 1))

    def levels(self) -> list[Level]:
        """Down, middle, up: the order of `modulations`."""
        return [*self.down, self.mid, *self.up]

    def modulations(self, steps: torch.Tensor, cond: torch.Tensor) -> list[torch.Tensor]:
        """Every block's FiLM scales and shifts (B, 2 c) for diffusion steps (B,) and the condition (B, cond_dim):
        they depend on the step and the observation only, so sampling computes them for all its steps at once."""
        c = torch.cat([self.step_embedding(steps), cond], dim=-1)
        return [block.film(c) for level in self.levels() for block in (level.first, level.second)]

    def denoise(self, x: torch.Tensor, films: list[torch.Tensor]) -> torch.Tensor:
        """The UNet on noisy actions (B, horizon, action_dim), the blocks' modulations given (`modulations`)."""
        pairs = [films[k:k + 2] for k in range(0, len(films), 2)]  # per level, in the order of `levels`
        h = x.transpose(1, 2)
        skips = []
        level: Level
        for level, f in zip(self.down, pairs, strict=False):  # type: ignore[assignment]
            h = level.blocks(h, f)
            skips.append(h)
            h = level.resample(h)
        h = self.mid.blocks(h, pairs[len(self.down)])
        for level, f in zip(self.up, pairs[len(self.down) + 1:], strict=True):  # type: ignore[assignment]
            h = level.resample(level.blocks(torch.cat([h, skips.pop()], dim=1), f))
        out: torch.Tensor = self.out(h)
        return out.transpose(1, 2)

    def forward(self, x: torch.Tensor, steps: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return self.denoise(x, self.modulations(steps, cond))
