"""The policy's configuration, saved in every checkpoint beside the weights (LeRobot's pattern)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

DEFAULT_CKPT = Path(__file__).resolve().parent / "default" / "model.pt"  # the committed small checkpoint
POSE_DIM = 9  # position + rot6d
ACTION_DIM = POSE_DIM + 2  # + gripper closed, progress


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
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["down_dims"] = list(self.down_dims)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PolicyConfig:
        known = {k: v for k, v in d.items() if k in cls.__dataclass_fields__}
        if "down_dims" in known:
            known["down_dims"] = tuple(known["down_dims"])
        return cls(**known)
