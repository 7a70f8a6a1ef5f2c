"""The safety layer every end-effector command passes: finite values, a workspace box, reachability, Cartesian
velocity and acceleration limits (the Franka Panda's, from libfranka), and an e-stop that latches until reset.
Refused commands are counted by reason; a rate-limited one is moved as far as the limits allow."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

Reachable = Callable[[np.ndarray, np.ndarray], bool]


@dataclass(frozen=True)
class Limits:
    """Workspace (world frame: table top at z = 0, robot base at x = -0.55 m) and the Panda's Cartesian limits
    (libfranka: 1.7 m/s, 13 m/s^2, 2.5 rad/s, 25 rad/s^2)."""

    workspace_min: tuple[float, float, float] = (-0.30, -0.55, 0.0)
    workspace_max: tuple[float, float, float] = (0.45, 0.55, 0.75)
    max_velocity: float = 1.7
    max_acceleration: float = 13.0
    max_rotational_velocity: float = 2.5
    max_rotational_acceleration: float = 25.0


@dataclass
class Verdict:
    """What the layer made of a command: the pose to send (None when refused) and why."""

    position: np.ndarray | None
    quat: np.ndarray | None
    reason: str | None = None  # why it was refused or limited
    limited: bool = False

    @property
    def ok(self) -> bool:
        return self.position is not None


class SafetyLayer:
    """Stateful: the limits apply to the change from the last command sent. `reachable` (optional) checks a pose
    with inverse kinematics."""

    def __init__(self, limits: Limits | None = None, reachable: Reachable | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.limits = limits or Limits()
        self.reachable, self.clock = reachable, clock
        self.counts: Counter[str] = Counter()
        self.estopped = False
        self._last: tuple[np.ndarray, Rotation, float] | None = None
        self._velocity = np.zeros(3)
        self._omega = 0.0

    def reset(self, position: np.ndarray, quat: np.ndarray) -> None:
        """Start from the robot's present pose, at rest."""
        self._last = (np.asarray(position, float), Rotation.from_quat(quat), self.clock())
        self._velocity, self._omega = np.zeros(3), 0.0

    def engage_estop(self) -> None:
        self.estopped = True
        self.counts["estop"] += 1

    def release_estop(self) -> None:
        self.estopped = False

    def _refuse(self, reason: str) -> Verdict:
        self.counts[reason.split(":")[0]] += 1
        return Verdict(None, None, reason)

    def check(self, position: np.ndarray, quat: np.ndarray) -> Verdict:
        """The command to send for a requested pose, or a refusal with its reason."""
        if self.estopped:
            return self._refuse("estop: the e-stop is engaged; reset it first")
        p, q = np.asarray(position, float), np.asarray(quat, float)
        if p.shape != (3,) or q.shape != (4,) or not (np.isfinite(p).all() and np.isfinite(q).all()):
            return self._refuse("invalid: a pose needs 3 finite position and 4 finite quaternion values")
        if np.linalg.norm(q) < 1e-6:
            return self._refuse("invalid: the quaternion is zero")
        lo, hi = np.array(self.limits.workspace_min), np.array(self.limits.workspace_max)
        if (p < lo).any() or (p > hi).any():
            return self._refuse(f"workspace: {np.round(p, 3).tolist()} is outside the box {lo.tolist()} .. "
                                f"{hi.tolist()}")
        if self.reachable is not None and not self.reachable(p, q):
            return self._refuse(f"unreachable: no joint solution reaches {np.round(p, 3).tolist()}")
        return self._rate_limit(p, Rotation.from_quat(q))

    def _rate_limit(self, p: np.ndarray, r: Rotation) -> Verdict:
        now = self.clock()
        if self._last is None:
            self._last = (p, r, now)
            return Verdict(p, r.as_quat())
        p0, r0, t0 = self._last
        dt = max(now - t0, 1e-3)
        lim = self.limits
        v = (p - p0) / dt
        which = []
        dv = v - self._velocity
        if np.linalg.norm(dv) > lim.max_acceleration * dt:
            v = self._velocity + dv * (lim.max_acceleration * dt / np.linalg.norm(dv))
            which.append("acceleration")
        if np.linalg.norm(v) > lim.max_velocity:
            v = v * (lim.max_velocity / np.linalg.norm(v))
            which.append("velocity")
        angle = float((r0.inv() * r).magnitude())
        omega = angle / dt
        allowed = min(lim.max_rotational_velocity, self._omega + lim.max_rotational_acceleration * dt)
        fraction = 1.0
        if omega > allowed:
            fraction, omega = allowed / omega, allowed
            which.append("rotation")
        p_out = p0 + v * dt
        r_out = Slerp([0.0, 1.0], Rotation.concatenate([r0, r]))(fraction) if angle > 0 else r
        self._last, self._velocity, self._omega = (p_out, r_out, now), v, omega
        for w in which:
            self.counts[f"rate_limited_{w}"] += 1
        return Verdict(p_out, r_out.as_quat(), f"rate_limited: slowed to the {' and '.join(which)} limits"
                       if which else None, bool(which))
