"""A 1-D conditional UNet over the action horizon with FiLM conditioning (after Chi et al., Diffusion Policy's
ConditionalUnet1D): small residual blocks whose channels are scaled and shifted by the diffusion step's
embedding concatenated with the observation features."""

from __future__ import annotations

import itertools
import math

import torch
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
