"""The gateway's task runner feeds the policy as the served checkpoint learnt: a symmetric frame read at world
heading 0 for a checkpoint of data format 6 or later (`Info.symmetric_yaw` "world"), at the body's yaw before."""

from __future__ import annotations

import threading

import numpy as np
from scipy.spatial.transform import Rotation

from funcanon.transfer import matrix
from services.gateway.drivers import Observation
from services.gateway.runner import Runner, Task
from services.gateway.settings import GatewaySettings
from services.gen.funcanon.v1 import policy_pb2

TCP = matrix(np.array([0.1, 0.2, 0.3]), np.array([1.0, 0.0, 0.0, 0.0]))


class TurnedCup:
    """A driver whose cup stands at one place, turned by `yaw` about its axis; the hand stays where it is."""

    def __init__(self, yaw: float) -> None:
        self.cup = matrix(np.array([0.05, -0.1, 0.0]), Rotation.from_euler("z", yaw).as_quat())

    def observe(self) -> Observation:
        return Observation(TCP, {"cup": self.cup}, None)


def _poses(symmetric_yaw: str, yaw: float, symmetric: bool = True) -> np.ndarray:
    runner = Runner(Task("grasp the cup", "sim", {}), GatewaySettings(), threading.Event())
    try:
        runner.info = policy_pb2.PolicyInfo(obs_horizon=3, horizon=16, n_action_steps=8, symmetric_yaw=symmetric_yaw)
        o_frame = matrix(np.array([0.0, 0.0, 0.05]), np.array([0.0, 0.0, 0.0, 1.0]))
        return runner._observer(TurnedCup(yaw), "cup", o_frame, symmetric, None, None).poses()  # type: ignore[arg-type]
    finally:
        runner.policy_channel.close()
        runner.http.close()


def test_a_world_checkpoint_sees_the_same_poses_however_the_cup_is_turned() -> None:
    a, b = _poses("world", 0.0), _poses("world", 2.0)
    assert a.shape == (3, 9) and np.allclose(a, b, atol=1e-9)


def test_a_body_checkpoint_and_an_asymmetric_frame_read_the_bodys_yaw() -> None:
    assert not np.allclose(_poses("body", 0.0), _poses("body", 2.0), atol=1e-3)
    assert not np.allclose(_poses("world", 0.0, symmetric=False), _poses("world", 2.0, symmetric=False), atol=1e-3)
