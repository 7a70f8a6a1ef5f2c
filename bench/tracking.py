"""What following objects in a depth camera costs on the real robot's path (`TrackedScene.observe`, issue 8): a
kettle and a cup on the sim's table, the sim's renderer standing in for the camera, each object moved a little
between frames; the time to track both per frame (the render timed apart), with tracking's window and with the
whole image back-projected as before it, at 320 x 240 and 640 x 480. The two give the same poses (tested).

Run: .venv/bin/python -m bench.tracking [--frames 10] [--record]; writes tracking.{json,md}
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np
import pybullet as pb

import funcanon.perception.depth as tracking
from bench.common import repo_path
from bench.stamp import ROOT, add_output_options, commit, output
from funcanon.objects import make_object
from funcanon.robot.scene import TrackedScene
from funcanon.sim.camera import Camera, WorldCamera
from funcanon.sim.world import World, true_pose

SIZES = ((320, 240), (640, 480))


class Frames:
    """The sim camera's frames rendered beforehand, handed out in turn: the timing is tracking's alone."""

    def __init__(self, camera: WorldCamera, frames: list[np.ndarray]) -> None:
        self.K, self.cam_to_base, self.frames, self.k = camera.K, camera.cam_to_base, frames, 0

    def frame(self) -> tuple[np.ndarray | None, np.ndarray]:
        depth = self.frames[self.k % len(self.frames)]
        self.k += 1
        return None, depth

    def close(self) -> None: ...


def whole_image(K: np.ndarray, cam_to_world: np.ndarray, centre: np.ndarray, radius: float,
                shape: tuple[int, ...]) -> tuple[slice, slice]:
    """Every pixel: tracking as it ran before its window (`tracking.sphere_window`)."""
    return slice(0, shape[0]), slice(0, shape[1])


def measure(frames: int) -> dict[str, Any]:
    objects = {"kettle": make_object("kettle", 4), "cup": make_object("cup", 2)}
    rows = []
    with World(seed=0) as w:
        w.add_object("kettle", objects["kettle"], (0.05, 0.05), yaw=0.7)
        w.add_object("cup", objects["cup"], (0.25, -0.1), yaw=0.1)
        w.step(60)
        start = {n: true_pose(w, n) for n in objects}
        for width, height in SIZES:
            camera = WorldCamera(w, Camera(eye=(0.45, -0.45, 0.5), target=(0.05, 0.05, 0.05), width=width,
                                           height=height))
            depths, renders = [], []
            for k in range(frames):  # the kettle slides 5 mm a frame
                p = start["kettle"][:3, 3] + [0.005 * k, 0.0, 0.0]
                pb.resetBasePositionAndOrientation(w.bodies["kettle"].uid, p.tolist(), w.pose("kettle")[1].tolist(),
                                                   physicsClientId=w.client)
                t0 = time.perf_counter()
                depths.append(camera.frame()[1])
                renders.append(time.perf_counter() - t0)
            pooled: dict[bool, list[float]] = {True: [], False: []}
            lost = {True: 0, False: 0}
            for window in (False, True) * 3:  # alternated, three rounds each: the machine's speed drifts
                saved = tracking.sphere_window
                if not window:
                    tracking.sphere_window = whole_image
                try:
                    scene = TrackedScene(start, {n: o.mesh for n, o in objects.items()}, Frames(camera, depths))
                    scene.observe(np.eye(4))  # the first call allocates
                    for _ in range(frames):
                        t0 = time.perf_counter()
                        scene.observe(np.eye(4))
                        pooled[window].append(time.perf_counter() - t0)
                    lost[window] += int(sum(scene.lost.values()))
                finally:
                    tracking.sphere_window = saved
            for window in (False, True):
                rows.append({"width": width, "height": height, "window": window, "objects": len(objects),
                             "observe_ms_p50": round(1000 * float(np.median(pooled[window])), 1),
                             "render_ms_p50": round(1000 * float(np.median(renders)), 1), "lost": lost[window]})
    return {"bench": "tracking", "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "commit": commit(ROOT),
            "frames": frames, "rows": rows}


def markdown(result: dict[str, Any]) -> str:
    lines = [f"# Tracking a kettle and a cup in depth frames (`python -m bench.tracking --frames {result['frames']}`, "
             f"{result['date']}, commit {result['commit']})", "",
             "| frame | back-projected | both objects tracked, p50 | the render, p50 (not counted) | lost |",
             "|---|---|---|---|---|"]
    for r in result["rows"]:
        lines.append(f"| {r['width']} x {r['height']} | {'the window' if r['window'] else 'the whole image'} | "
                     f"{r['observe_ms_p50']} ms | {r['render_ms_p50']} ms | {r['lost']} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10)
    add_output_options(ap, "tracking")
    args = ap.parse_args()
    path = output(args, "tracking") / "tracking.json"
    if args.frames < 1:
        ap.error("--frames must be at least 1")
    result = measure(args.frames)
    path.write_text(json.dumps(result, indent=1) + "\n")
    path.with_suffix(".md").write_text(markdown(result))
    print(markdown(result))
    print(f"wrote {repo_path(path)}")


if __name__ == "__main__":
    main()
