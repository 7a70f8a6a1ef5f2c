"""The PyBullet benchmark (issue 4): for each task and level, the scripted expert's success (target >= 95 %),
the paper's sub-task rates, wall time per episode (target <= 5 s) and physics steps per second of stepping
wall time with the task's particles (target >= 2,000); and the depth tracker's pose error against ground
truth, at registration and while the object moves.

Run: .venv/bin/python -m bench.sim [--episodes 20] [--record]; writes sim.json
"""

from __future__ import annotations

import argparse
import json
import time
from multiprocessing import Pool

import numpy as np

from bench.common import mapped
from bench.stamp import add_output_options, commit, output
from funcanon.sim.splits import LEVELS
from funcanon.sim.tasks import TASKS, EpisodeResult, run_episode, subtask_rates


def _episode(args: tuple[str, str, int]) -> EpisodeResult:
    return run_episode(*args)


def expert(episodes: int) -> dict[str, object]:
    jobs = [(t, lv, s) for t in TASKS for lv in LEVELS for s in range(episodes)]
    with Pool(2) as pool:
        results = mapped(pool, _episode, jobs, "expert episodes")
    table: dict[str, object] = {}
    for t in TASKS:
        for lv in LEVELS:
            rs = [r for r in results if r.task == t and r.level == lv]
            table[f"{t}/{lv}"] = {
                "episodes": len(rs), "success_rate": round(sum(r.success for r in rs) / len(rs), 3),
                "subtask_success_rate": subtask_rates([r.subtask_success for r in rs]),
                "seconds_per_episode_median": round(float(np.median([r.seconds for r in rs])), 2),
                "steps_per_s_median": round(float(np.median([r.sim_steps / r.step_seconds for r in rs])), 0),
                "failed": [{"seed": r.seed, "subtasks": r.subtask_success, "instances": r.instances}
                           for r in rs if not r.success],
            }
    return table


def depth_tracker(frames: int = 20) -> dict[str, object]:
    import pybullet as pb
    from scipy.spatial.transform import Rotation

    from funcanon.objects import make_object
    from funcanon.perception.depth import DepthTracker, pose_error
    from funcanon.sim.camera import Camera
    from funcanon.sim.world import World, true_pose

    out: dict[str, object] = {}
    for category, symmetric in (("mug", False), ("kettle", False), ("can", True)):
        obj = make_object(category, 0)
        with World(seed=0) as w:
            w.add_object(category, obj, (0.05, 0.05), yaw=0.7)
            w.step(60)
            cam = Camera(eye=(0.45, -0.45, 0.5), target=(0.05, 0.05, 0.05))
            rgb, depth, seg = cam.rgbd(w)
            tracker = DepthTracker(obj.mesh, cam.pose)
            t0 = time.perf_counter()
            first = tracker.register(cam.K, rgb, depth, seg == w.bodies[category].uid)
            reg_s = time.perf_counter() - t0
            reg = pose_error(first, true_pose(w, category), symmetric)
            errs, times = [], []
            uid = w.bodies[category].uid
            for _ in range(frames):  # 1 cm and 3 deg per frame
                p, q = w.pose(category)
                pb.resetBasePositionAndOrientation(uid, (p + np.array([0.01, 0.004, 0.0])).tolist(),
                                                   (Rotation.from_euler("z", 0.05) * Rotation.from_quat(q)).as_quat(),
                                                   physicsClientId=w.client)
                depth = cam.rgbd(w)[1]
                t0 = time.perf_counter()
                est = tracker.track(None, depth)
                times.append(time.perf_counter() - t0)
                errs.append(pose_error(est, true_pose(w, category), symmetric))
        e = np.array(errs)
        out[category] = {"symmetric": symmetric, "register_error_mm": round(reg[0] * 1000, 2),
                         "register_error_deg": round(reg[1], 2), "register_seconds": round(reg_s, 2),
                         "track_error_mm_median": round(float(np.median(e[:, 0])) * 1000, 2),
                         "track_error_mm_max": round(float(e[:, 0].max()) * 1000, 2),
                         "track_error_deg_median": round(float(np.median(e[:, 1])), 2),
                         "track_error_deg_max": round(float(e[:, 1].max()), 2),
                         "track_ms_median": round(float(np.median(times)) * 1000, 1), "frames": frames}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=20)
    add_output_options(ap, "sim")
    args = ap.parse_args()
    out: dict[str, object] = {"bench": "sim", "commit": commit(),
                              "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                              "targets": {"success_rate": 0.95, "seconds_per_episode": 5.0, "steps_per_s": 2000}}
    out["expert"] = expert(args.episodes)
    out["depth_tracker"] = depth_tracker()
    path = output(args, "sim") / "sim.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
