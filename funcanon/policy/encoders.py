"""The state encoders: PointNet++ set abstraction in plain torch (farthest point sampling, ball query, shared
MLP: no CUDA-only ops), the paper's 3-layer MLP on the relative pose, and a projection of the verb embedding."""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence
from typing import Generic, TypeVar

import torch
from torch import nn

T = TypeVar("T")


class CloudMemo(Generic[T]):
    """What a fixed cloud always gives (its grouping; its features while the weights stay), keyed by the cloud's
    bytes and a tag, bounded (oldest out). A batch holds few meshes, each many times, and so do chunks."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.entries: OrderedDict[tuple[Hashable, bytes], T] = OrderedDict()

    def lookup(self, clouds: torch.Tensor, compute: Callable[[torch.Tensor], Sequence[T]], tag: Hashable = None
               ) -> list[T]:
        """One result per cloud of `clouds` (U, ...); `compute` runs once, on those not remembered."""
        keys = [(tag, hashlib.blake2b(c.detach().cpu().numpy().tobytes(), digest_size=16).digest()) for c in clouds]
        missing = [k for k, key in enumerate(keys) if key not in self.entries]
        if missing:
            for k, value in zip(missing, compute(clouds[missing]), strict=True):
                self.entries[keys[k]] = value
        for key in keys:
            self.entries.move_to_end(key)
        out = [self.entries[key] for key in keys]
        while len(self.entries) > self.size:
            self.entries.popitem(last=False)
        return out

    def clear(self) -> None:
        """Forget everything (for features: the weights changed)."""
        self.entries.clear()


def farthest_point_sample(xyz: torch.Tensor, m: int) -> torch.Tensor:
    """Indices (B, m) of `m` points of `xyz` (B, N, 3), each the farthest from those chosen before it; the first
    is point 0 (deterministic)."""
    b, n, _ = xyz.shape
    chosen = torch.zeros(b, m, dtype=torch.long, device=xyz.device)
    dist = torch.full((b, n), float("inf"), device=xyz.device)
    last = torch.zeros(b, dtype=torch.long, device=xyz.device)
    rows = torch.arange(b, device=xyz.device)
    for k in range(m):
        chosen[:, k] = last
        d = ((xyz - xyz[rows, last][:, None, :]) ** 2).sum(-1)
        dist = torch.minimum(dist, d)
        last = dist.argmax(-1)
    return chosen


def ball_query(xyz: torch.Tensor, centers: torch.Tensor, radius: float, k: int) -> torch.Tensor:
    """Indices (B, m, k) of up to `k` points of `xyz` within `radius` of each centre, nearest first; where fewer
    are in the ball, the nearest one fills the rest."""
    d = torch.cdist(centers, xyz)  # (B, m, N)
    near, idx = d.topk(min(k, xyz.shape[1]), dim=-1, largest=False)
    return torch.where(near <= radius, idx, idx[..., :1])


def _gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, C) at idx (B, ...) -> (B, ..., C)."""
    b = x.shape[0]
    flat = idx.reshape(b, -1)
    out = torch.gather(x, 1, flat[..., None].expand(-1, -1, x.shape[-1]))
    return out.reshape(*idx.shape, x.shape[-1])


class SetAbstraction(nn.Module):
    """Sample `m` centres, group `k` neighbours within `radius`, run a shared MLP on (offset, features), max-pool.
    ReLU as in PointNet++: on the grouped points (the bulk of the encoder's work) Mish costs three times as much."""

    def __init__(self, m: int, radius: float, k: int, in_features: int, widths: tuple[int, ...]) -> None:
        super().__init__()
        self.m, self.radius, self.k = m, radius, k
        layers: list[nn.Module] = []
        c = in_features + 3
        for w in widths:
            layers += [nn.Linear(c, w), nn.LayerNorm(w), nn.ReLU()]
            c = w
        self.mlp = nn.Sequential(*layers)

    def group(self, xyz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The grouping, which depends on the points alone: centre indices (B, m), neighbour indices (B, m, k)."""
        centre_idx = farthest_point_sample(xyz, self.m)
        return centre_idx, ball_query(xyz, _gather(xyz, centre_idx), self.radius, self.k)

    def forward(self, xyz: torch.Tensor, features: torch.Tensor,
                groups: tuple[torch.Tensor, torch.Tensor] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        centre_idx, idx = self.group(xyz) if groups is None else groups
        centres = _gather(xyz, centre_idx)
        grouped = torch.cat([_gather(xyz, idx) - centres[:, :, None, :], _gather(features, idx)], dim=-1)
        return centres, self.mlp(grouped).max(dim=2).values


class PointCloudEncoder(nn.Module):
    """(B, N, 4) points (x, y, z in the object's functional frame, functional mask) -> (B, out) features."""

    def __init__(self, out_features: int = 128) -> None:
        super().__init__()
        self.sa1 = SetAbstraction(64, 0.05, 16, 1, (32, 64))
        self.sa2 = SetAbstraction(16, 0.12, 16, 64, (64, 128))
        self.head = nn.Sequential(nn.Linear(128 + 3, out_features), nn.Mish(), nn.Linear(out_features, out_features))
        # the sampling and grouping (a quarter of the encoder's time in training) depend on the points alone
        self.groupings: CloudMemo[tuple[torch.Tensor, ...]] = CloudMemo(1024)

    def _groupings(self, xyz: torch.Tensor) -> list[tuple[torch.Tensor, ...]]:
        c1, n1 = self.sa1.group(xyz)
        c2, n2 = self.sa2.group(_gather(xyz, c1))
        return list(zip(c1, n1, c2, n2, strict=True))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        xyz, feat = points[..., :3].contiguous(), points[..., 3:].contiguous()
        c1, n1, c2, n2 = (torch.stack(g) for g in zip(*self.groupings.lookup(xyz, self._groupings), strict=True))
        xyz, feat = self.sa1(xyz, feat, (c1, n1))
        xyz, feat = self.sa2(xyz, feat, (c2, n2))
        pooled = torch.cat([feat, xyz], dim=-1).max(dim=1).values  # where the parts are, as well as what they are
        return self.head(pooled)


def pose_mlp(in_features: int, out_features: int = 64) -> nn.Sequential:
    """The paper's 3-layer MLP on the relative pose (position + rot6d over the observation horizon)."""
    return nn.Sequential(nn.Linear(in_features, out_features), nn.Mish(), nn.Linear(out_features, out_features),
                         nn.Mish(), nn.Linear(out_features, out_features))
