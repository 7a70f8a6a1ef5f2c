"""bench/stack_scene.py's stand-in policy: an episode's own recorded chunks, by time and by state."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from bench.stack_scene import RecordedChunks
from funcanon.policy.config import PolicyConfig
from funcanon.policy.model import Observation
from funcanon.policy.verbs import verb_embedding


def _episode(path: Path) -> Path:
    """Two steps of 20 frames whose poses count the frame (position x = frame / 100)."""
    arrays = {}
    for k, verb in enumerate(("grasp", "pour")):
        relative = np.zeros((20, 9), np.float32)
        relative[:, 0] = np.arange(20) / 100 + k
        relative[:, 3], relative[:, 7] = 1.0, 1.0
        arrays.update({f"step{k}/relative": relative, f"step{k}/gripper_closed": np.full(20, k == 1),
                       f"step{k}/progress": np.linspace(0, 1, 20, dtype=np.float32),
                       f"step{k}/meta": np.asarray(json.dumps({"verb": verb}))})
    np.savez(path, **arrays)  # type: ignore[arg-type]
    return path


def _obs(x: float, verb: str) -> Observation:
    pose = torch.tensor([[x, 0, 0, 1, 0, 0, 0, 1, 0]], dtype=torch.float32)
    return Observation(pose.repeat(2, 1)[None], torch.zeros(1, 8, 4), torch.zeros(1, 8, 4),
                       torch.as_tensor(verb_embedding(verb))[None])


def test_by_time_gives_the_windows_the_executor_reaches(tmp_path: Path) -> None:
    cfg = PolicyConfig()
    chunks = RecordedChunks(_episode(tmp_path / "e.npz"), cfg, "time")
    first = chunks.sample(_obs(5.0, "pour"))[0].numpy()  # where the actor is does not matter by time
    assert first.shape == (cfg.horizon, 11) and np.allclose(first[:, 0], 1 + np.arange(1, 17) / 100)
    second = chunks.sample(_obs(5.0, "pour"))[0].numpy()
    assert np.allclose(second[:, 0], 1 + np.minimum(np.arange(9, 25), 19) / 100)  # padded on with the last frame
    assert np.allclose(second[:, 9], 1.0) and np.allclose(second[-1, 10], 1.0)  # gripper closed, progress at the end
    grasp = chunks.sample(_obs(5.0, "grasp"))[0].numpy()  # each step keeps its own count
    assert np.allclose(grasp[:, 0], np.arange(1, 17) / 100)


def test_by_state_starts_at_the_nearest_recorded_frame(tmp_path: Path) -> None:
    chunks = RecordedChunks(_episode(tmp_path / "e.npz"), PolicyConfig(), "state")
    out = chunks.sample(_obs(1.112, "pour"))[0].numpy()
    assert np.isclose(out[0, 0], 1.12)  # nearest frame 11: the window starts at frame 12
