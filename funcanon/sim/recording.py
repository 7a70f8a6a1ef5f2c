"""Demonstration recording from the sim at a fixed rate of simulated time (>= 10 Hz)."""

from __future__ import annotations

import numpy as np

from funcanon.demonstration import Demonstration
from funcanon.objects.mesh_io import mesh_sha256
from funcanon.sim.world import World


def record_demonstration(world: World, task: str, hz: float = 10.0) -> Demonstration:
    """Attach a recorder to `world`; the returned Demonstration fills as the world steps."""
    demo = Demonstration(task=task, hz=hz)
    for name, body in world.bodies.items():
        demo.scene[name] = {"category": body.category or "", "mesh_sha256": mesh_sha256(body.mesh)}
        demo.objects[name] = []

    def frame(w: World) -> None:
        demo.times.append(w.steps * w.time_step)
        pos, quat = w.ee_pose()
        demo.ee.append(np.concatenate([pos, quat]))
        demo.ee_command.append(w.commanded_pose())
        demo.gripper.append(w.gripper_opening())
        demo.gripper_closed.append(w.gripper_closed)
        demo.held.append(w.held() or "")
        demo.pushed.append(w.pushed)
        for name in demo.objects:
            p, q = w.pose(name)
            demo.objects[name].append(np.concatenate([p, q]))

    world.observe(frame, every=world.steps_per_frame(hz))
    return demo
