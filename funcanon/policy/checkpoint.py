"""The policy's checkpoint file (`model.pt`): its format, saved atomically, loaded with a clear error for a file
that is not one. Training writes it, serving and evaluation read it; neither needs the other."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from funcanon.policy.config import PolicyConfig
from funcanon.policy.model import FuncDiffuser

FORMAT = "funcanon-policy-2"  # 2: ReLU in the set abstraction (same shapes as 1, other activations)


def save_file(obj: dict[str, Any], path: Path) -> None:
    """`obj` to `path` through a temporary file beside it: a reader never sees half a checkpoint."""
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


class CheckpointError(ValueError):
    """A checkpoint that is missing or not one this code can load; the message says which."""


def save_policy(model: FuncDiffuser, path: Path, run: dict[str, Any] | None = None) -> Path:
    """`model.pt`: the weights, the config and how they were made; what `load_policy` and the services load."""
    save_file({"format": FORMAT, "config": model.config.to_dict(),
           "state_dict": {k: v.cpu() for k, v in model.state_dict().items()}, "run": run or {}}, path)
    return path


def load_policy(path: Path, device: str = "cpu") -> FuncDiffuser:
    """A trained policy from `model.pt`, in eval mode."""
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        state = torch.load(path, map_location=device, weights_only=True)
    except Exception as e:  # torch raises many kinds on a file that is not a checkpoint
        raise CheckpointError(f"{path} is not a policy checkpoint: {type(e).__name__}") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a {FORMAT} checkpoint")
    model = FuncDiffuser(PolicyConfig.from_dict(state["config"]))
    try:
        model.load_state_dict(state["state_dict"])
    except RuntimeError as e:
        raise CheckpointError(f"{path} does not fit this policy: {str(e).splitlines()[0]}") from None
    return model.to(device).eval()
