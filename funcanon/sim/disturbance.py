"""Pushes off the commanded path while a demonstration is recorded (DART, Laskey et al. 2017): at random moments the
arm is sent a few centimetres and degrees off what the expert or the replay commands, then let go, so that the
recording holds states off the demonstrated path and the way back onto it. A policy in closed loop meets such
states (its chunks start 1.5-3 cm off); demonstrations recorded without pushes never show them. The frames
recorded during a push are marked (`World.pushed`): what the arm did then is not what anyone commanded, and a
training window whose future runs through them is left out (`funcanon.policy.dataset`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from funcanon.sim.world import World


@dataclass(frozen=True)
class Disturbance:
    """How hard and how often to push: each push's offset is Gaussian, `position_m` per axis and `rotation_deg`
    of turn (spread over the three axes); the time between pushes and their length are uniform over the ranges."""

    position_m: float
    rotation_deg: float = 0.0
    every_s: tuple[float, float] = (1.5, 3.0)
    duration_s: tuple[float, float] = (0.2, 0.4)

    def __post_init__(self) -> None:
        if not (self.position_m >= 0 and self.rotation_deg >= 0):
            raise ValueError("a disturbance's size must be at least 0")
        if not (0 < self.every_s[0] <= self.every_s[1] and 0 < self.duration_s[0] <= self.duration_s[1]):
            raise ValueError("a disturbance's intervals must be positive ranges (low <= high)")

    def attach(self, world: World, seed: int, hz: float = 10.0) -> None:
        """Push `world`'s arm from now on, deciding at `hz` (a recorder's rate, so that pushes start and end on
        its frames); the pushes are drawn for `seed` from a stream of their own, so the scene's draws stay the
        same with and without them."""
        rng = np.random.default_rng([seed, 0x5055])
        world.observe(Pusher(self, rng, world.steps * world.time_step), every=world.steps_per_frame(hz))


class Pusher:
    """The world observer that starts and ends the pushes of a `Disturbance`."""

    def __init__(self, disturbance: Disturbance, rng: np.random.Generator, now: float) -> None:
        self.d, self.rng = disturbance, rng
        self.next = now + rng.uniform(*disturbance.every_s)
        self.until: float | None = None

    def offset(self) -> np.ndarray:
        turn = self.rng.normal(0.0, np.radians(self.d.rotation_deg) / np.sqrt(3), size=3)
        return np.r_[self.rng.normal(0.0, self.d.position_m, size=3), turn]

    def __call__(self, world: World) -> None:
        now = world.steps * world.time_step
        if self.until is not None and now >= self.until:
            world.push(None)
            self.until, self.next = None, now + self.rng.uniform(*self.d.every_s)
        elif self.until is None and now >= self.next:
            world.push(self.offset())
            self.until = now + self.rng.uniform(*self.d.duration_s)
