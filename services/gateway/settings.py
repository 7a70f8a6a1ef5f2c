"""Gateway settings (FUNCANON_ prefix): where the other services are, the control rate, the safety limits and the
real arm."""

from __future__ import annotations

from typing import Literal

from pydantic import PositiveFloat, PositiveInt

from services.common.settings import ServiceSettings


class GatewaySettings(ServiceSettings):
    port: int = 8005
    decomposer_url: str = "http://127.0.0.1:8001"
    aligner_url: str = "http://127.0.0.1:8002"
    policy_target: str = "127.0.0.1:50051"  # gRPC
    sim_target: str = "127.0.0.1:50052"  # gRPC
    rate_hz: float = 100.0  # commands to the driver per second
    watchdog_ms: float = 200.0  # no fresh command for this long: hold the pose and end the stream
    chunk_timeout_s: float = 5.0  # a policy chunk later than this fails the step
    step_limit_s: float = 20.0  # one plan step's limit in the robot's time (the sim's clock; a real arm's: the wall's)
    settle_mm: float = 5.0  # a grasp closes (a place opens) once the hand is this near the step's last pose, has
    # stopped short of it ...
    settle_s: float = 3.0  # ... or after this long: a real arm trails the commands (franky re-plans each 50 ms)
    lead_s: float = 0.2  # ask for the next chunk when this much of the current part is left; the rest of the chunk
    # is queued behind each part, so a late chunk has the lead, the chunk's remaining poses and watchdog_ms before
    # the watchdog holds the arm (how it was chosen: docs/experiments.md, "gateway_lead")
    chunk_ahead_s: float = 0.1  # carry each chunk out this far ahead of its timing: the poses due by the robot's time
    # since the observation, plus this, are skipped (docs/experiments.md, "gateway_ahead")
    grasp_attempts: PositiveInt = 1  # how often a grasp may run whose gripper closed on nothing (1: never again)
    back_off_speed: PositiveFloat = 0.3  # m/s, the hand's way back to where such a grasp began
    max_tasks: int = 1  # tasks running at once (one robot)
    task_ttl_s: PositiveInt = 7 * 24 * 3600  # how long a finished task's record is kept (in Redis)
    task_history: PositiveInt = 1000  # at most this many records kept, the oldest dropped first
    tasks_per_minute: PositiveInt = 30  # POST /tasks per key and minute (429 beyond)
    max_task_mb: PositiveInt = 70  # a POST /tasks body: one 50 MB mesh in base64 (or smaller ones; larger scenes
    # give the aligner their meshes first, POST /align, and name them by mesh_key)
    loop_priority: int = 10  # SCHED_FIFO priority of the control loop's thread (needs CAP_SYS_NICE); 0: normal
    gil_switch_ms: float = 0.5  # how long another thread may hold the GIL before the control loop's turn (Python: 5)
    workspace_min: tuple[float, float, float] = (-0.30, -0.55, 0.0)  # m, the sim's world frame
    workspace_max: tuple[float, float, float] = (0.45, 0.55, 0.75)
    max_velocity: float = 1.7  # m/s (libfranka's Panda limits)
    max_acceleration: float = 13.0
    max_rotational_velocity: float = 2.5
    max_rotational_acceleration: float = 25.0
    franka_host: str = "172.16.0.2"  # the robot's control box (tasks with "driver": "franka")
    franka_realtime_ignore: bool = False  # libfranka's RealtimeConfig.Ignore: simulators and test benches only
    franka_dynamics_factor: float = 0.1  # franky's share of the Panda's velocity, acceleration and jerk limits
    franka_workspace_min: tuple[float, float, float] = (0.25, -0.55, 0.0)  # m, the robot's base frame (the sim's
    franka_workspace_max: tuple[float, float, float] = (1.0, 0.55, 0.75)  # box: its Panda stands at x = -0.55)
    franka_camera: Literal["none", "realsense"] = "none"  # what follows the objects: "none", their poses as
    # registered in the request; "realsense", a depth camera from there on (needs pyrealsense2)
    franka_camera_pose: str = ""  # a JSON file of the camera's pose in the base frame (hand-eye calibration)
    franka_camera_serial: str = ""  # which RealSense ("": the one attached)
    franka_table_z: float = 0.0  # m, the table top in the base frame: tracking leaves out the points at or below it
