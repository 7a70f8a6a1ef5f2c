"""Where the liquid leaves (issue 55): for each spouted family and each vessel without a spout, the scripted
expert's pour into a bowl (instances it can hold by their handle), watched from the particles. Per family: the
distance from the pour/active functional point (the spout's outlet, or the rim's centre) to where each particle
left the vessel (median, p90; target <= 15 mm median for a spout), the tilt at which 60 % had left, the deepest
tilt, the pour's success and the physics steps per second of stepping wall time (target >= 2,000).

Run: .venv/bin/python -m bench.liquid [--instances 6] [--record]; writes liquid.json
"""

from __future__ import annotations

import argparse
import json
import time
from multiprocessing import Pool
from typing import Any

import numpy as np

from bench.common import mapped
from bench.stamp import add_output_options, commit, machine, machine_speed, output
from funcanon.objects import make_object
from funcanon.objects.families import ProceduralObject
from funcanon.sim.cavity import LIQUID_RADIUS
from funcanon.sim.experts import pour_expert
from funcanon.sim.splits import usable
from funcanon.sim.stream import StreamLog
from funcanon.sim.tasks import PARTICLES, Scene, build_world, succeeded

SPOUTED = ("kettle", "teapot", "watering can", "pitcher")
OPEN = ("mug", "teacup")  # the expert pours a vessel held by its handle
SHARE = 0.6


def functional_point(obj: ProceduralObject) -> np.ndarray:
    """The pour/active point from the ground truth: the spout's outlet, or the centre of the rim's faces."""
    if obj.outlet is not None:
        return obj.outlet
    c = obj.mesh.triangles_center[obj.labels == "rim"]
    w = obj.mesh.area_faces[obj.labels == "rim"]
    return np.asarray((c * w[:, None]).sum(axis=0) / w.sum())


def usable_seeds(category: str, n: int) -> list[int]:
    """The first `n` instances of a family that the robot can pour with (a handle it can pinch)."""
    seeds: list[int] = []
    for s in range(200):
        if len(seeds) == n:
            break
        if usable("actor", make_object(category, s)):
            seeds.append(s)
    return seeds


def pour(job: tuple[str, int, bool]) -> dict[str, Any]:
    """One expert pour of instance `seed` of `category` into a bowl; `watched` records where the liquid leaves
    (the watcher's looks count as stepping time, so steps per second are measured unwatched)."""
    category, seed, watched = job
    actor = make_object(category, seed)
    target = make_object("bowl", 6)
    scene = Scene("pour", {"actor": actor, "target": target})
    t0 = time.perf_counter()
    with build_world(scene, seed, np.random.default_rng(seed)) as world:
        log = StreamLog(actor.category, actor).attach(world) if watched else None
        held = pour_expert(world, actor.category, actor, target.category, target)
        ok = held and succeeded(world, scene)
        row = {"category": category, "seed": seed, "held": held, "success": bool(ok),
               "steps_per_s": world.steps / world.step_seconds, "seconds": time.perf_counter() - t0}
    if log is not None:
        d = np.linalg.norm(log.exit_points() - functional_point(actor), axis=1) * 1000
        row |= {"left": len(d), "exit_mm": d.tolist(), "tilt_at_60": log.tilt_when(SHARE),
                "deepest_tilt": log.deepest_tilt()}
    return row


def summarise(rows: list[dict[str, Any]], speeds: list[float]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for category in [*SPOUTED, *OPEN]:
        rs = [r for r in rows if r["category"] == category]
        d = np.concatenate([r["exit_mm"] for r in rs]) if rs else np.zeros(0)
        tilts = [r["tilt_at_60"] for r in rs if r["tilt_at_60"] is not None]
        out[category] = {
            "instances": len(rs), "spout": category in SPOUTED,
            "exit_mm_median": round(float(np.median(d)), 1) if len(d) else None,
            "exit_mm_p90": round(float(np.percentile(d, 90)), 1) if len(d) else None,
            "tilt_at_60_deg_median": round(float(np.median(tilts)), 1) if tilts else None,
            "reached_60": f"{len(tilts)}/{len(rs)}",
            "deepest_tilt_deg_median": round(float(np.median([r["deepest_tilt"] for r in rs])), 1),
            "success": f"{sum(r['success'] for r in rs)}/{len(rs)}",
        }
    out["steps_per_s_median_unwatched"] = round(float(np.median(speeds)), 0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--instances", type=int, default=6)
    add_output_options(ap, "liquid")
    args = ap.parse_args()
    speed = machine_speed()
    jobs = [(c, s) for c in (*SPOUTED, *OPEN) for s in usable_seeds(c, args.instances)]
    with Pool(2) as pool:
        rows = mapped(pool, pour, [(c, s, True) for c, s in jobs], "pours watched")
        speeds = [r["steps_per_s"] for r in mapped(pool, pour, [(c, s, False) for c, s in jobs], "pours unwatched")]
    out = {"bench": "liquid", "commit": commit(), "machine": machine(speed),
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           "liquid": {"particles": PARTICLES, "radius_mm": LIQUID_RADIUS * 1000},
           "targets": {"spout_exit_mm_median": 15, "steps_per_s": 2000},
           "families": summarise(rows, speeds), "episodes": rows}
    path = output(args, "liquid") / "liquid.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out["families"], indent=2))


if __name__ == "__main__":
    main()
