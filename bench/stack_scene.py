"""The stack's end-to-end task in one process: "pour water from the kettle into the cup" on the scene the sim
service sets up for the gateway (pose level, test split, the kettle and the cup named: their instance 0), run
closed loop by `funcanon.rollout.episode` with each checkpoint given (default: the project's default, which the
stack serves), on episode seeds 0 to N-1, and by the scripted
expert on the same scenes (whether they can be done at all); with `--data`, each checkpoint also on the data set's own
kettle -> cup pours (the scenes it was trained on, placed as their replays were), and on those scenes the executor
fed each episode's own recorded chunks in place of a policy's: by time (the chunk that starts where the executor
has got to in the recording) and by state (the chunk that starts at the recorded frame nearest the pose observed),
which tells what a policy that had learnt its training episodes exactly would do. It tells the policy's share of
the gateway's end-to-end result (bench.gateway) from the services'.

Run: .venv/bin/python -m bench.stack_scene [--ckpt PATH ...] [--episodes 10] [--data DIR] [--workers 2]
     [--record]; writes stack_scene.json and .md
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from functools import cache
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bench.common import mapped, repo_path
from bench.stamp import ROOT, add_output_options, commit, describe, machine, machine_speed, output
from bench.tables import one_torch_thread
from funcanon.datagen import Job, Settings, file_sha256, target_scene
from funcanon.policy.config import DEFAULT_CKPT, PolicyConfig
from funcanon.policy.dataset import (
    PolicyDataset,
    Step,
    episode_steps,
    read_index,
    symmetric_yaw,
)
from funcanon.policy.model import Observation
from funcanon.policy.verbs import verb_embedding
from funcanon.sim.tasks import Scene

CATEGORIES = {"actor": "kettle", "target": "cup"}
STEP_LIMIT_S = 20.0  # the gateway's (services/gateway/settings.py)
EXPERT = "scripted expert"
RECORDED = ("recorded chunks by time", "recorded chunks by state")


class RecordedChunks(torch.nn.Module):
    """Stands in for the policy on one training episode: each chunk asked for is the episode's own, recorded one
    (relative poses, gripper, progress) for the step whose verb is asked, taken as the data set's windows are
    (`PolicyDataset.window`), from the frame the executor has reached (`by="time"`: n_action_steps more each call)
    or from the recorded frame nearest the last pose observed (`by="state"`: position, and rot6d at 0.1 m)."""

    def __init__(self, episode: Path, config: PolicyConfig, by: str) -> None:
        super().__init__()
        self.config, self.by = config, by
        self._device = torch.nn.Parameter(torch.zeros(1), requires_grad=False)  # PolicyRunner reads its device
        none = np.zeros((0, 4), np.float32)  # the clouds: the recording does not need them
        steps = [Step(meta["verb"], relative, channels, none, none)
                 for meta, relative, channels, _ in episode_steps(episode)]
        self.windows = PolicyDataset(steps, config, augment=False)
        self.verbs = [verb_embedding(s.verb) for s in steps]
        self.calls = [0] * len(steps)

    def sample(self, obs: Observation, generator: torch.Generator | None = None) -> torch.Tensor:
        verb = obs.verb[0].numpy()
        k = int(np.argmin([np.abs(v - verb).max() for v in self.verbs]))
        relative = self.windows.steps[k].relative
        if self.by == "time":
            t = min(self.calls[k] * self.config.n_action_steps, len(relative) - 1)
        else:
            seen = obs.poses[0, -1].numpy()
            t = int(np.argmin(np.linalg.norm(relative[:, :3] - seen[:3], axis=1)
                              + 0.1 * np.linalg.norm(relative[:, 3:] - seen[3:], axis=1)))
        self.calls[k] += 1
        return torch.as_tensor(self.windows.window(k, t)[1], dtype=torch.float32)[None]


def episode(job: tuple[str, str, str]) -> dict[str, Any]:
    """One episode: (checkpoint or EXPERT, "stack" or a data set's directory, episode seed or the data set's job)."""
    from funcanon.policy.compiled import frozen_policy
    from funcanon.rollout.episode import run_policy_episode

    ckpt, scenes, which = job
    if ckpt == EXPERT:
        from funcanon.sim.tasks import run_episode

        e = run_episode("pour", "pose", int(which), "test", categories=CATEGORIES)
        failure = None if e.success else "the expert's pour failed"
        outcome: tuple[Any, ...] = (e.success, e.subtask_success, failure, e.instances, [])
    elif ckpt in RECORDED:
        scene, seed, level = training_scene(Path(scenes), which)
        config = PolicyConfig(symmetric_yaw=symmetric_yaw(Path(scenes)))  # the frames the data's poses are in
        recorded = RecordedChunks(Path(scenes) / _index(Path(scenes))["jobs"][which]["file"], config,
                                  "time" if ckpt == RECORDED[0] else "state")
        r = run_policy_episode(recorded, "pour", level, seed, "train",  # type: ignore[arg-type]
                               step_limit_s=STEP_LIMIT_S, scene=scene)
        outcome = (r.success, r.subtask_success, r.failure, r.instances, r.steps)
    else:
        if scenes == "stack":
            r = run_policy_episode(frozen_policy(Path(ckpt)), "pour", "pose", int(which), "test",
                                   categories=CATEGORIES, step_limit_s=STEP_LIMIT_S)
        else:
            scene, seed, level = training_scene(Path(scenes), which)
            r = run_policy_episode(frozen_policy(Path(ckpt)), "pour", level, seed, "train",
                                   step_limit_s=STEP_LIMIT_S, scene=scene)
        outcome = (r.success, r.subtask_success, r.failure, r.instances, r.steps)
    keys = ("success", "subtask_success", "failure", "instances", "steps")
    return {"ckpt": ckpt, "scenes": scenes, "episode": which, **dict(zip(keys, outcome, strict=True))}


_index = cache(read_index)  # read once per process: every episode looks its job up


def training_jobs(data: Path) -> list[str]:
    """The data set's validated kettle -> cup pours (its job keys)."""
    return [k for k, j in _index(data)["jobs"].items() if j["task"] == "pour" and j.get("success")
            and [j["instances"][r][0] for r in ("actor", "target")] == [CATEGORIES["actor"], CATEGORIES["target"]]]


def training_scene(data: Path, key: str) -> tuple[Scene, int, str]:
    """A data set's episode's scene, placement seed and level, as its replay had them."""
    index = _index(data)
    j = index["jobs"][key]
    scene, seed = target_scene(Settings.from_dict(index["settings"]), Job(j["task"], j["base"], j["level"], j["copy"]))
    return scene, seed, str(j["level"])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ckpt", type=Path, action="append", help="a checkpoint (repeat for several; default: the "
                                                               "project's default, which the stack serves)")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--data", type=Path, help="a `funcanon datagen` directory: run each checkpoint on its kettle -> "
                                              "cup pours' own scenes too (what it was trained on)")
    ap.add_argument("--workers", type=int, default=2)
    add_output_options(ap, "stack_scene")
    args = ap.parse_args()
    ckpts = [p.resolve() for p in (args.ckpt or [DEFAULT_CKPT])]
    missing = [str(p) for p in ckpts if not p.is_file()]
    if missing:
        sys.exit(f"no checkpoint at {', '.join(missing)}")
    if args.data is not None and not (args.data / "index.json").is_file():
        sys.exit(f"{args.data} is not a data set: no index.json")
    speed = machine_speed()
    t0 = time.perf_counter()
    sources = [(str(c), "stack") for c in ckpts] + [(EXPERT, "stack")]
    jobs = [(c, "stack", str(s)) for c, _ in sources for s in range(args.episodes)]
    if args.data is not None:
        data = str(args.data.resolve())
        sources += [(str(c), data) for c in [*ckpts, *RECORDED]]
        jobs += [(str(c), data, k) for c in [*ckpts, *RECORDED] for k in training_jobs(args.data)]
    with get_context("spawn").Pool(args.workers, initializer=one_torch_thread) as pool:
        runs = mapped(pool, episode, jobs, "kettle -> cup episodes")
    rows = []
    for c, scenes in sources:
        mine = [r for r in runs if (r["ckpt"], r["scenes"]) == (c, scenes)]
        named = c == EXPERT or c in RECORDED
        rows.append({"checkpoint": c if named else repo_path(Path(c)),
                     "sha256": None if named else file_sha256(Path(c)),
                     "scenes": "stack" if scenes == "stack" else f"training ({repo_path(Path(scenes))})",
                     "episodes": len(mine), "successes": sum(r["success"] for r in mine),
                     "grasped": sum(r["subtask_success"][0] for r in mine),
                     "failures": sorted({r["failure"] for r in mine if r["failure"]})})
    command = f"python -m bench.stack_scene --episodes {args.episodes} " + " ".join(f"--ckpt {repo_path(c)}"
                                                                                  for c in ckpts)
    if args.data is not None:
        command += f" --data {repo_path(args.data.resolve())}"
    out = {"bench": "stack_scene", "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           "code": commit(ROOT), "seconds": round(time.perf_counter() - t0, 1),
           "task": "pour water from the kettle into the cup", "categories": CATEGORIES,
           "step_limit_s": STEP_LIMIT_S, "command": command, "rows": rows,
           "episodes": [{**r, "ckpt": r["ckpt"] if r["ckpt"] in (EXPERT, *RECORDED) else repo_path(Path(r["ckpt"])),
                         "scenes": r["scenes"] if r["scenes"] == "stack" else repo_path(Path(r["scenes"]))}
                        for r in runs], "machine": (stamp := machine(speed))}
    results = output(args, "stack_scene")
    results.mkdir(parents=True, exist_ok=True)
    (results / "stack_scene.json").write_text(json.dumps(out, indent=1) + "\n")
    lines = [f"# The stack's pour in one process ({out['date']}, code {out['code']})", "",
             f"`{out['command']}`: kettle 0 -> cup 0, pose level, episode seeds 0-{args.episodes - 1}, "
             f"{STEP_LIMIT_S:.0f} s a step; with --data, each checkpoint also on the data set's own kettle -> cup "
             "pours, placed as their replays were.", "", "| checkpoint | scenes | success | grasp held | failures |",
             "|---|---|---|---|---|"]
    lines += [f"| {r['checkpoint']} | {r['scenes']} | {r['successes']} of {r['episodes']} | {r['grasped']} of "
              f"{r['episodes']} | {'; '.join(r['failures']) or '-'} |" for r in rows]
    lines += ["", f"While it ran, {describe(stamp)}."]
    (results / "stack_scene.md").write_text("\n".join(lines) + "\n")
    for r in rows:
        print(f"{r['checkpoint']} on {r['scenes']} scenes: {r['successes']} of {r['episodes']} (grasp held "
              f"{r['grasped']})")


if __name__ == "__main__":
    main()
