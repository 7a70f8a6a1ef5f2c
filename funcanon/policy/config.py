"""The policy's configuration, saved in every checkpoint beside the weights (LeRobot's pattern)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, get_type_hints

DEFAULT_CKPT = Path(__file__).resolve().parent / "default" / "model.pt"  # the committed small checkpoint
POSE_DIM = 9  # position + rot6d
ACTION_DIM = POSE_DIM + 2  # + gripper closed, progress
MIN_POINTS = 64  # the centroids of the encoder's first set abstraction (encoders.PointCloudEncoder)
MAX_POINTS = 448  # the points of the gripper's cloud (perception.GRIPPER_CLOUD)


@dataclass
class PolicyConfig:
    obs_horizon: int = 2  # relative poses observed (the present one and those before it)
    horizon: int = 16  # poses predicted per chunk
    n_action_steps: int = 8  # of which the executor carries out this many before it observes again
    n_points: int = 256  # points per cloud fed to the encoder
    pose_features: int = 64  # the paper's 3-layer MLP on the relative pose
    cloud_features: int = 128  # PointNet++ set abstraction, per cloud
    verb_features: int = 64
    down_dims: tuple[int, ...] = (64, 128, 192)
    kernel_size: int = 5
    diffusion_step_features: int = 32
    train_timesteps: int = 100  # the paper: 100 training steps, 10 inference steps (DDIM)
    inference_steps: int = 10
    prediction_type: str = "sample"  # SPOT's choice
    lr: float = 1e-3  # the paper: 1e-4 over 5,000 epochs; over the ~30 of a CPU budget 1e-3 fits closer (README)
    weight_decay: float = 1e-6
    batch_size: int = 64
    ema_decay: float = 0.995
    pose_noise_m: float = 0.001  # SPOT's augmentation: small noise on the observed pose
    pose_noise_deg: float = 5.0
    # how the poses read a symmetric object's frame (a cup's opening): at the object's own yaw ("body", data formats
    # up to 5), or at world heading 0 ("world", format 6: `funcanon.transfer.observed_frame`); set from the data
    symmetric_yaw: str = "body"

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["down_dims"] = list(self.down_dims)
        return d

    def with_settings(self, settings: Sequence[str]) -> PolicyConfig:
        """This configuration with `KEY=VALUE` settings applied (`funcanon train --set`), checked; ValueError says
        which setting is wrong and why."""
        hints = get_type_hints(PolicyConfig)
        settable = [k for k in hints if k not in FROM_THE_DATA]
        changes: dict[str, Any] = {}
        for item in settings:
            key, sep, text = (part.strip() for part in item.partition("="))
            if not sep or key not in settable:
                raise ValueError(f"'{item}' is not a setting: give KEY=VALUE, KEY one of {', '.join(settable)}")
            changes[key] = _parse(key, hints[key], text)
        config = replace(self, **changes)
        config.check()
        return config

    def check(self) -> None:
        """ValueError for a configuration the model cannot be built or trained with."""
        sizes = {k: v for k, v in asdict(self).items() if isinstance(v, int) and not isinstance(v, bool)}
        if bad := [k for k, v in sizes.items() if v < 1]:
            raise ValueError(f"{', '.join(bad)} must be at least 1")
        if bad := [k for k in ("lr", "weight_decay", "ema_decay", "pose_noise_m", "pose_noise_deg")
                   if getattr(self, k) < 0]:
            raise ValueError(f"{', '.join(bad)} must not be negative")
        if not self.down_dims or any(d < 8 or d % 8 for d in self.down_dims):
            raise ValueError("down_dims needs one or more channel widths, each a multiple of 8 (the group norms' "
                             "groups), e.g. 64,128,192")
        if self.horizon % 2 ** (len(self.down_dims) - 1):
            raise ValueError(f"horizon ({self.horizon}) must be divisible by {2 ** (len(self.down_dims) - 1)}: "
                             f"each of the UNet's {len(self.down_dims) - 1} downsamplings halves it")
        if self.kernel_size % 2 == 0:
            raise ValueError(f"kernel_size ({self.kernel_size}) must be odd, to keep the chunk's length")
        if self.diffusion_step_features < 4 or self.diffusion_step_features % 2:
            raise ValueError("diffusion_step_features must be even and at least 4 (sines and cosines)")
        if not MIN_POINTS <= self.n_points <= MAX_POINTS:
            raise ValueError(f"n_points ({self.n_points}) must lie in {MIN_POINTS}-{MAX_POINTS}: the set "
                             f"abstraction's first {MIN_POINTS} centroids, the gripper's {MAX_POINTS} points")
        if self.n_action_steps > self.horizon:
            raise ValueError(f"n_action_steps ({self.n_action_steps}) cannot exceed horizon ({self.horizon})")
        if self.inference_steps > self.train_timesteps:
            raise ValueError(f"inference_steps ({self.inference_steps}) cannot exceed train_timesteps "
                             f"({self.train_timesteps})")
        if self.prediction_type not in ("sample", "epsilon"):
            raise ValueError(f"prediction_type '{self.prediction_type}': choose sample or epsilon")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PolicyConfig:
        known = {k: v for k, v in d.items() if k in cls.__dataclass_fields__}
        if "down_dims" in known:
            known["down_dims"] = tuple(known["down_dims"])
        return cls(**known)


FROM_THE_DATA = ("symmetric_yaw",)  # set by training from the data set, not by hand


def _parse(key: str, hint: Any, text: str) -> Any:
    """A setting's value from its text, by the field's type."""
    try:
        if hint in (int, float, str):
            return hint(text)
        return tuple(int(v) for v in text.split(","))  # down_dims
    except ValueError:
        kind = {int: "a whole number", float: "a number", str: "a word"}.get(hint, "whole numbers separated by commas")
        raise ValueError(f"{key}={text}: {key} takes {kind}") from None
