"""The PyBullet world (issue 4, first part): physics steps per second of wall time, for the robot and objects
alone and with liquid particles in a hollow cup (target >= 2,000 steps/s with the particles), and the put_in
expert at pose level over 50 seeds (targets: success >= 95 %, <= 5 s per episode).

Run: .venv/bin/python bench/sim.py ; writes bench/results/sim.json
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from funcanon.objects import make_object  # noqa: E402
from funcanon.sim.tasks import run_put_in  # noqa: E402
from funcanon.sim.world import World  # noqa: E402


def rate(world: World, steps: int = 960) -> float:
    t0 = time.perf_counter()
    world.step(steps)
    return round(steps / (time.perf_counter() - t0), 1)


def main() -> None:
    out: dict[str, object] = {"bench": "sim", "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    with World(seed=0) as w:
        out["robot_and_table_steps_per_s"] = rate(w)
        w.add_object("can", make_object("can", 1), (0.0, 0.0))
        cup = make_object("cup", 0)
        w.add_object("cup", cup, (0.15, 0.2))
        out["cup_hulls"] = len(cup.part.convex)
        out["with_can_and_cup_steps_per_s"] = rate(w)
        for n in (10, 40):
            w.fill("cup", n if n == 10 else n - 10, 0.005,
                   inner_radius=float(cup.params["radius_bottom"]) - float(cup.params["wall"]))
            w.step(240)
            out[f"with_{n}_particles_steps_per_s"] = rate(w)
    out["target_steps_per_s"] = 2000
    episodes = [run_put_in(seed) for seed in range(50)]
    out["put_in_pose_expert"] = {
        "episodes": len(episodes), "success_rate": sum(e.success for e in episodes) / len(episodes),
        "subtask_success_rate": [sum(e.subtask_success[k] for e in episodes) / len(episodes) for k in (0, 1)],
        "seconds_per_episode_median": round(sorted(e.seconds for e in episodes)[len(episodes) // 2], 3),
        "target_seconds_per_episode": 5.0, "target_success_rate": 0.95,
    }
    path = ROOT / "bench" / "results" / "sim.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
