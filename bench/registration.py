"""The depth tracker's first pose over an object's headings: each object alone on the table at 8 headings, seen by
the executor's camera, registered by `DepthTracker.register` with the upright headings (the default) and with
global registration's pose alone (`yaw_step_deg=None`, without the upright headings); the error of the grasp
frame's origin (where the policy's grasp goes), the rotation error (for a symmetric object the tilt of its axis)
and the time a registration takes.

Run: .venv/bin/python -m bench.registration [--headings 8]
     [--record]; writes registration.json and .md
"""

from __future__ import annotations

import argparse
import json
import time
from functools import cache
from typing import Any

import numpy as np

from bench.stamp import add_output_options, commit, output
from funcanon.objects import make_object
from funcanon.perception.depth import DepthTracker, pose_error
from funcanon.policy.perception import perceive
from funcanon.rollout.world import scene_camera
from funcanon.sim.world import World, true_pose

OBJECTS = {"mug": False, "watering can": False, "kettle": False, "teapot": False, "can": True}  # -> symmetric
WAYS = {"upright headings (default)": 30.0, "global registration alone": None}
HELD_M = 0.01  # a grasp frame further off than this: the fingers close beside the handle


@cache
def grasp_frame(category: str) -> np.ndarray:
    """Instance 0's grasp frame in its mesh (the aligner's, once per category)."""
    return perceive(make_object(category, 0).mesh, category, "grasp", "passive", "functional", 256).frame.matrix


def register(category: str, yaw: float, yaw_step_deg: float | None) -> dict[str, float]:
    """One registration of instance 0 of `category` at heading `yaw` (rad), seen as the executor sees it."""
    obj, grasp = make_object(category, 0), grasp_frame(category)
    with World(seed=0) as w:
        w.add_object(category, obj, (0.05, 0.05), yaw=yaw)
        w.step(60)
        camera = scene_camera()
        rgb, depth, seg = camera.rgbd(w)
        tracker = DepthTracker(obj.mesh, camera.pose, floor_z=0.0, yaw_step_deg=yaw_step_deg)
        t0 = time.perf_counter()
        pose = tracker.register(camera.K, rgb, depth, seg == w.bodies[category].uid)
        seconds = time.perf_counter() - t0
        truth = true_pose(w, category)
    return {"frame_mm": 1000 * float(np.linalg.norm((pose @ grasp)[:3, 3] - (truth @ grasp)[:3, 3])),
            "deg": pose_error(pose, truth, OBJECTS[category])[1], "seconds": seconds}


def measure(headings: int = 8, objects: tuple[str, ...] = tuple(OBJECTS)) -> dict[str, Any]:
    """Every object at `headings` headings, both ways: how many registrations are right, their errors and time."""
    yaws = np.arange(headings) * 2 * np.pi / headings
    rows: list[dict[str, Any]] = []
    for category in objects:
        for way, step in WAYS.items():
            runs = [register(category, float(y), step) for y in yaws]
            ok = [r["frame_mm"] < 1000 * HELD_M and r["deg"] < 5.0 for r in runs]
            rows.append({"object": category, "way": way, "right": int(sum(ok)), "headings": len(runs),
                         "frame_mm": [round(r["frame_mm"], 1) for r in runs],
                         "deg": [round(r["deg"], 1) for r in runs],
                         "seconds_p50": round(float(np.median([r["seconds"] for r in runs])), 2)})
            print(rows[-1], flush=True)
    return {"bench": "registration", "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "commit": commit(),
            "command": f"python -m bench.registration --headings {headings}", "rows": rows}


def markdown(result: dict[str, Any]) -> str:
    lines = [f"# The depth tracker's first pose over each object's headings ({result['date']}, commit "
             f"{result['commit']})", "", "Instance 0 of each object alone on the table, the executor's camera; a "
             "registration is right where the grasp frame lies within 1 cm and the rotation within 5° (a can: its "
             "axis's tilt). `" + result["command"] + "`.", "",
             "| object | way | right | grasp frame error by heading (mm) | rotation error (°) | time p50 |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['object']} | {r['way']} | {r['right']} of {r['headings']} | "
              f"{', '.join(f'{e:g}' for e in r['frame_mm'])} | {', '.join(f'{e:g}' for e in r['deg'])} | "
              f"{r['seconds_p50']} s |" for r in result["rows"]]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--headings", type=int, default=8)
    add_output_options(ap, "registration")
    args = ap.parse_args()
    result = measure(args.headings)
    out = output(args, "registration")
    (out / "registration.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "registration.md").write_text(markdown(result))


if __name__ == "__main__":
    main()
