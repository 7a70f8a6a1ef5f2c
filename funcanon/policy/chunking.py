"""Which of the policy's poses to carry out, and when a step is done: the first poses of each chunk, unless the
chunk's progress leaps ahead of what the chunk before it predicted for the same moment.

Why: the progress channel is learnt from the time through each demonstrated step, and some states occur both
early and late in a step (a mug lowered towards the bowl passes where the demonstrations lift it as they tilt
back), so the policy now and then draws a chunk from the step's end, progress and poses together, while the step
is under way. A new draw from the same observation gives the same chunk (DDIM is nearly deterministic there), so
the follower carries out the rest of the previous chunk instead, once, which moves the actor on along the plan
it was following and out of the ambiguous state."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from funcanon.policy.config import ACTION_DIM, POSE_DIM

DONE = 0.9  # a step is done when the last pose carried out is past this much of it
MAX_LEAP = 0.2  # how far a chunk's progress may run ahead of the previous chunk's prediction for the same moment


@dataclass(frozen=True)
class ActionChunk:
    """What the policy predicts for the next `horizon` moments: the actor's functional frame in the object's
    (position + rot6d, (H, 9)), the gripper's channel (H,; closed above 0.5) and the step's progress (H,; 0 to 1)."""

    poses: np.ndarray
    gripper: np.ndarray
    progress: np.ndarray

    @classmethod
    def from_array(cls, out: np.ndarray) -> ActionChunk:
        """From the model's (H, 11) rows: pose, gripper, progress."""
        out = np.asarray(out)
        if out.ndim != 2 or out.shape[1] != ACTION_DIM:
            raise ValueError(f"an action chunk is (horizon, {ACTION_DIM}), got {out.shape}")
        return cls(out[:, :POSE_DIM], out[:, POSE_DIM], out[:, POSE_DIM + 1])

    def __len__(self) -> int:
        return len(self.poses)

    def __getitem__(self, s: slice) -> ActionChunk:
        return ActionChunk(self.poses[s], self.gripper[s], self.progress[s])

    @property
    def closed(self) -> np.ndarray:
        """(H,) bool: the gripper closed at each pose."""
        return np.asarray(self.gripper) > 0.5

    def then(self, other: ActionChunk) -> ActionChunk:
        """This chunk's poses followed by `other`'s."""
        return ActionChunk(np.r_[self.poses, other.poses], np.r_[self.gripper, other.gripper],
                           np.r_[self.progress, other.progress])


class ChunkFollower:
    """Picks the `n` poses to carry out from each new chunk of one step, and says when it is done."""

    def __init__(self, n: int, max_leap: float = MAX_LEAP) -> None:
        self.n, self.max_leap = n, max_leap
        self.previous: ActionChunk | None = None  # the plan being followed: the chunk poses are taken from
        self.fell_back = False
        self.leaps = 0  # chunks set aside for leaping ahead
        self.done = False

    def leap(self, chunk: ActionChunk) -> float:
        """How far `chunk`'s progress after its first `n` poses runs ahead of the previous plan's for that moment
        (0 without a previous plan)."""
        if self.previous is None:
            return 0.0
        expected = self.previous.progress[min(2 * self.n, len(self.previous)) - 1]
        return float(chunk.progress[self.n - 1] - expected)

    def next(self, chunk: ActionChunk) -> ActionChunk:
        """The next `n` poses: `chunk`'s first, or, where it leaps more than `max_leap` ahead and the last
        poses were not already a fallback, the previous plan's next `n` (where it holds that many)."""
        fallback = self.previous is not None and len(self.previous) >= 2 * self.n and not self.fell_back
        if fallback and self.leap(chunk) > self.max_leap:
            assert self.previous is not None
            part = self.previous[self.n:2 * self.n]
            rest = self.previous[self.n:]
            self.previous = rest.then(ActionChunk(*(np.repeat(a[-1:], self.n, axis=0)
                                                    for a in (rest.poses, rest.gripper, rest.progress))))
            self.fell_back, self.leaps = True, self.leaps + 1
        else:
            part, self.previous, self.fell_back = chunk[:self.n], chunk, False
        self.done = bool(part.progress[-1] > DONE)
        return part

    def ahead(self) -> ActionChunk:
        """The (horizon - n) poses after the last part in the plan being followed: what a robot can carry on
        with while the next chunk is late (the gateway queues them behind each part; a new part replaces them)."""
        if self.previous is None:
            raise RuntimeError("no chunk followed yet")
        return self.previous[self.n:]
