"""Training samples from a `funcanon datagen` directory: per AVO step and frame, the observed relative poses, both
point clouds in their own frames with the functional mask, the verb, and the next `horizon` relative poses with
the gripper and progress channels. A window whose future runs through frames where the arm was pushed off its
commands (a DART data set: `funcanon.sim.disturbance`) is left out: nobody commanded what it did then; the
windows that start as a push ends, off the path, with the way back as their future, are what such data adds."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from funcanon.policy.config import PolicyConfig
from funcanon.policy.model import Observation
from funcanon.policy.perception import cloud_in_frame, gripper_cloud
from funcanon.policy.verbs import verb_embedding
from funcanon.schemas import GRIPPER


class DataError(ValueError):
    """The data directory cannot be trained on; the message says why."""


def read_index(data: Path) -> dict[str, Any]:
    """A data set's index.json."""
    index_path = data / "index.json"
    if not index_path.exists():
        raise DataError(f"{data} is not a data set: no index.json (make one with `funcanon datagen`)")
    index: dict[str, Any] = json.loads(index_path.read_text())
    return index


def symmetric_yaw(data: Path) -> str:
    """How a data set's poses read a symmetric object's frame (PolicyConfig.symmetric_yaw): at world heading 0
    from data format 6 on, at the object's own yaw before."""
    return "world" if read_index(data).get("settings", {}).get("format_version", 0) >= 6 else "body"


@dataclass
class Step:
    verb: str
    relative: np.ndarray  # (T, 9)
    channels: np.ndarray  # (T, 2): gripper closed, progress
    actor_cloud: np.ndarray  # (n, 4)
    object_cloud: np.ndarray  # (n, 4)
    actor_category: str = ""  # what the step was recorded with: for reports (the model sees only the clouds)
    object_category: str = ""
    pushed: np.ndarray | None = None  # (T,) bool: frames recorded while the arm was pushed; None: never


def episode_steps(path: Path) -> list[tuple[dict[str, Any], np.ndarray, np.ndarray, np.ndarray | None]]:
    """The AVO steps of one episode file, in order: (meta, relative poses (T, 9), gripper and progress (T, 2),
    the frames recorded while the arm was pushed (T,), or None where none was or the file predates pushes)."""
    out = []
    with np.load(path) as z:
        k = 0
        while f"step{k}/meta" in z.files:
            channels = np.c_[z[f"step{k}/gripper_closed"].astype(np.float32), z[f"step{k}/progress"]]
            pushed = z[f"step{k}/pushed"].astype(bool) if f"step{k}/pushed" in z.files else None
            out.append((json.loads(str(z[f"step{k}/meta"])), z[f"step{k}/relative"].astype(np.float32),
                        channels.astype(np.float32), pushed if pushed is not None and pushed.any() else None))
            k += 1
    return out


def load_steps(data: Path, n_points: int) -> list[Step]:
    """Every AVO step of every validated episode of a data set."""
    index = read_index(data)
    meshes: dict[str, dict[str, np.ndarray]] = {}

    def mesh(sha: str) -> dict[str, np.ndarray]:
        if sha not in meshes:
            path = data / "meshes" / f"{sha}.npz"
            if not path.exists():
                raise DataError(f"the data set lacks the point cloud of mesh {sha}")
            with np.load(path) as z:
                meshes[sha] = {k: z[k] for k in z.files}
        return meshes[sha]

    def cloud(sha: str | None, verb: str, role: str) -> np.ndarray:
        if sha is None:
            return gripper_cloud(n_points)
        m = mesh(sha)
        if f"frame/{verb}/{role}" not in m:
            raise DataError(f"the data set lacks the {verb}/{role} frame of mesh {sha}: make it again")
        return cloud_in_frame(m["points"], m[f"frame/{verb}/{role}"], m[f"mask/{verb}/{role}"], n_points)

    steps = []
    # in the jobs' order, not the index's: that is the order the data set's workers finished them in, which
    # differs from one making of the same data set to the next (and with it the batches and the weights)
    for _, entry in sorted(index["jobs"].items()):
        if not entry.get("file"):
            continue
        for meta, relative, channels, pushed in episode_steps(data / entry["file"]):
            verb = meta["verb"]
            actor = None if meta["actor"] == GRIPPER else meta["actor_mesh_sha256"]
            steps.append(Step(verb, relative, channels, cloud(actor, verb, "active"),
                              cloud(meta["object_mesh_sha256"], verb, "passive"), meta.get("actor_category", ""),
                              meta.get("object_category", ""), pushed))
    if not steps:
        raise DataError(f"{data} holds no validated episode to train on")
    return steps


class PolicyDataset(torch.utils.data.Dataset):
    """(step, frame) windows; observed poses are padded back with the first frame, actions forward with the last.
    Windows whose actions run through a pushed frame are left out."""

    def __init__(self, steps: list[Step], config: PolicyConfig, augment: bool = True, seed: int = 0) -> None:
        self.steps, self.config, self.augment = steps, config, augment
        self.items = [(i, t) for i, s in enumerate(steps) for t in self.starts(s)]
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return len(self.items)

    def starts(self, s: Step) -> np.ndarray:
        """The frames a window of step `s` may start at: each one whose next `horizon` frames were not pushed."""
        n = len(s.relative)
        if s.pushed is None:
            return np.arange(n)
        future = np.clip(np.arange(n)[:, None] + np.arange(1, self.config.horizon + 1)[None], 0, n - 1)
        return np.flatnonzero(~s.pushed[future].any(axis=1))

    def window(self, i: int, t: int) -> tuple[np.ndarray, np.ndarray]:
        s, c = self.steps[i], self.config
        n = len(s.relative)
        obs_idx = np.clip(np.arange(t - c.obs_horizon + 1, t + 1), 0, n - 1)
        act_idx = np.clip(np.arange(t + 1, t + 1 + c.horizon), 0, n - 1)
        return s.relative[obs_idx].copy(), np.c_[s.relative[act_idx], s.channels[act_idx]]

    def __getitem__(self, k: int) -> dict[str, np.ndarray]:
        i, t = self.items[k]
        poses, actions = self.window(i, t)
        if self.augment:
            poses = perturb(poses, self.rng, self.config.pose_noise_m, self.config.pose_noise_deg)
        s = self.steps[i]
        return {"poses": poses.astype(np.float32), "actions": actions.astype(np.float32),
                "actor_points": s.actor_cloud, "object_points": s.object_cloud,
                "verb": verb_embedding(s.verb).astype(np.float32)}


def perturb(poses: np.ndarray, rng: np.random.Generator, noise_m: float, noise_deg: float) -> np.ndarray:
    """Small pose noise (SPOT's augmentation): Gaussian on the position, a random small turn of the rotation."""
    out = poses.copy()
    out[:, :3] += rng.normal(0.0, noise_m, size=(len(poses), 3))
    turn = Rotation.from_rotvec(rng.normal(0.0, np.radians(noise_deg) / np.sqrt(3), size=3))
    rot = np.stack([poses[:, 3:6], poses[:, 6:9], np.cross(poses[:, 3:6], poses[:, 6:9])], axis=-1)
    turned = turn.as_matrix()[None] @ rot
    out[:, 3:6], out[:, 6:9] = turned[:, :, 0], turned[:, :, 1]
    return out


def as_observation(batch: dict[str, torch.Tensor]) -> Observation:
    return Observation(batch["poses"], batch["actor_points"], batch["object_points"], batch["verb"])
