"""Which of the policy's poses to carry out, and when a step is done: the first poses of each chunk, unless the
chunk's progress leaps ahead of what the chunk before it predicted for the same moment.

Why: the progress channel is learnt from the time through each demonstrated step, and some states occur both
early and late in a step (a mug lowered towards the bowl passes where the demonstrations lift it as they tilt
back), so the policy now and then draws a chunk from the step's end, progress and poses together, while the step
is under way. A new draw from the same observation gives the same chunk (DDIM is nearly deterministic there), so
the follower carries out the rest of the previous chunk instead, once, which moves the actor on along the plan
it was following and out of the ambiguous state."""

from __future__ import annotations

import numpy as np

PROGRESS = 10  # the progress channel of an (horizon, 11) chunk
DONE = 0.9  # a step is done when the last pose carried out is past this much of it
MAX_LEAP = 0.2  # how far a chunk's progress may run ahead of the previous chunk's prediction for the same moment


class ChunkFollower:
    """Picks the `n` poses to carry out from each new chunk (horizon, 11) of one step, and says when it is done."""

    def __init__(self, n: int, max_leap: float = MAX_LEAP) -> None:
        self.n, self.max_leap = n, max_leap
        self.previous: np.ndarray | None = None  # the plan being followed: the chunk poses are taken from
        self.fell_back = False
        self.leaps = 0  # chunks set aside for leaping ahead
        self.done = False

    def leap(self, chunk: np.ndarray) -> float:
        """How far `chunk`'s progress after its first `n` poses runs ahead of the previous plan's for that moment
        (0 without a previous plan)."""
        if self.previous is None:
            return 0.0
        expected = self.previous[min(2 * self.n, len(self.previous)) - 1, PROGRESS]
        return float(chunk[self.n - 1, PROGRESS] - expected)

    def next(self, chunk: np.ndarray) -> np.ndarray:
        """The next `n` poses (n, 11): `chunk`'s first, or, where it leaps more than `max_leap` ahead and the last
        poses were not already a fallback, the previous plan's next `n` (where it holds that many)."""
        fallback = self.previous is not None and len(self.previous) >= 2 * self.n and not self.fell_back
        if fallback and self.leap(chunk) > self.max_leap:
            assert self.previous is not None
            part = self.previous[self.n:2 * self.n]
            rest = self.previous[self.n:]
            self.previous = np.concatenate([rest, np.repeat(rest[-1:], self.n, axis=0)])
            self.fell_back, self.leaps = True, self.leaps + 1
        else:
            part, self.previous, self.fell_back = chunk[:self.n], chunk, False
        self.done = bool(part[-1, PROGRESS] > DONE)
        return part

    def ahead(self) -> np.ndarray:
        """(horizon - n, 11): the poses after the last part in the plan being followed: what a robot can carry on
        with while the next chunk is late (the gateway queues them behind each part; a new part replaces them)."""
        if self.previous is None:
            raise RuntimeError("no chunk followed yet")
        return self.previous[self.n:]
