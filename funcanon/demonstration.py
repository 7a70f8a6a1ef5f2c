"""A demonstration: what a recorder saw at a fixed rate during one episode (pure numpy; no simulator inside).

Per frame: time, the world pose of every object and of the end effector (position + quat_xyzw), the end-effector
pose last commanded (the action, which the measured pose follows with a lag), the gripper's opening, whether it
is commanded closed, which object it holds, and whether the arm was being pushed off its commands (a DART
disturbance: `funcanon.sim.disturbance`). Plus the scene: each object's name, category
and mesh SHA-256.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class Demonstration:
    task: str
    hz: float
    times: list[float] = field(default_factory=list)
    ee: list[np.ndarray] = field(default_factory=list)  # (7,) position + quat_xyzw
    ee_command: list[np.ndarray] = field(default_factory=list)  # (7,) the commanded TCP pose
    gripper: list[float] = field(default_factory=list)  # finger opening (m)
    held: list[str] = field(default_factory=list)  # "" when nothing is held
    gripper_closed: list[bool] = field(default_factory=list)  # the command, which leads the opening
    objects: dict[str, list[np.ndarray]] = field(default_factory=dict)  # name -> (7,) poses
    scene: dict[str, dict[str, str]] = field(default_factory=dict)  # name -> {"category", "mesh_sha256"}
    pushed: list[bool] = field(default_factory=list)  # per frame; empty when loaded from a file that predates it

    def __len__(self) -> int:
        return len(self.times)

    def object_poses(self, name: str) -> np.ndarray:
        return np.asarray(self.objects[name])

    def strayed(self, name: str) -> tuple[float, float]:
        """How far object `name` strayed from its first recorded pose over the demonstration: the largest distance
        (m) and the largest turn (degrees)."""
        poses = self.object_poses(name)
        moved = np.linalg.norm(poses[:, :3] - poses[0, :3], axis=1).max()
        cos_half = np.clip(np.abs(poses[:, 3:] @ poses[0, 3:]), 0.0, 1.0).min()
        return float(moved), float(np.degrees(2.0 * np.arccos(cos_half)))

    def save(self, path: str | Path) -> Path:
        """One compressed npz file per demonstration."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, np.ndarray] = {f"object/{k}": np.asarray(v) for k, v in self.objects.items()}
        arrays.update(task=np.asarray(self.task), hz=np.asarray(self.hz), times=np.asarray(self.times),
                      ee=np.asarray(self.ee), ee_command=np.asarray(self.ee_command), gripper=np.asarray(self.gripper),
                      held=np.asarray(self.held), gripper_closed=np.asarray(self.gripper_closed, dtype=bool),
                      pushed=np.asarray(self.pushed, dtype=bool),
                      scene=np.asarray([[k, v["category"], v["mesh_sha256"]] for k, v in self.scene.items()]))
        np.savez_compressed(path, **arrays)  # type: ignore[arg-type]
        return path

    @classmethod
    def load(cls, path: str | Path) -> Demonstration:
        with np.load(path, allow_pickle=False) as z:
            objects = {k.split("/", 1)[1]: list(z[k]) for k in z.files if k.startswith("object/")}
            scene = {row[0]: {"category": row[1], "mesh_sha256": row[2]} for row in z["scene"].tolist()}
            return cls(str(z["task"]), float(z["hz"]), z["times"].tolist(), list(z["ee"]), list(z["ee_command"]),
                       z["gripper"].tolist(), z["held"].tolist(), z["gripper_closed"].tolist(), objects, scene,
                       z["pushed"].tolist() if "pushed" in z.files else [])

