"""How closely a policy reproduces its own training data (open loop): for windows of a data set, one sampled chunk
against the recorded one, per verb (or per verb, actor and object: `--by pairing`) — the position error over the
executed part of the chunk and at its first pose, the progress error, the share of wrong gripper commands — beside
holding the present pose still. A policy that cannot reproduce its training windows will not succeed closed loop;
one that can and still fails closed loop generalises poorly.

Run: .venv/bin/python -m bench.policy_fit --data DIR [--ckpt PATH] [--windows 128] [--by verb|pairing]
                                         [--out FILE]
     [--name NAME] [--record]; writes NAME.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from bench.stamp import add_output_options, commit, output
from funcanon.geometry import from_rot6d
from funcanon.policy.checkpoint import load_policy
from funcanon.policy.config import DEFAULT_CKPT
from funcanon.policy.dataset import PolicyDataset, Step, as_observation, load_steps
from funcanon.policy.model import FuncDiffuser


def _turn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (deg) between the rot6d rotations of two (..., >= 9) pose arrays."""
    ra, rb = (from_rot6d(x[..., :9].reshape(-1, 9))[:, :3, :3] for x in (a, b))
    return np.degrees(Rotation.from_matrix(np.transpose(ra, (0, 2, 1)) @ rb).magnitude())


def group(step: Step, by: str) -> str:
    """The report's row of a step: its verb, or its verb, actor and object ("pour kettle -> cup")."""
    return step.verb if by == "verb" else f"{step.verb} {step.actor_category} -> {step.object_category}"


def fit(model: FuncDiffuser, data: Path, windows: int = 128, seed: int = 0, by: str = "verb"
        ) -> dict[str, dict[str, float]]:
    """Per verb (or pairing): median and p90 position error (mm) and median rotation error (deg) over the executed
    part of the chunk and at its first pose, the same for holding still, the median progress error and the share of
    wrong gripper commands, on up to `windows` windows."""
    steps = load_steps(data, model.config.n_points)
    ds = PolicyDataset(steps, model.config, augment=False)
    rng, k = np.random.default_rng(seed), model.config.n_action_steps
    out = {}
    rows = [group(s, by) for s in steps]
    for row in sorted(set(rows)):
        idx = [n for n, (i, _) in enumerate(ds.items) if rows[i] == row]
        items = [ds[int(n)] for n in rng.choice(idx, size=min(windows, len(idx)), replace=False)]
        batch = {key: torch.from_numpy(np.stack([it[key] for it in items])) for key in items[0]}
        pred = model.sample(as_observation(batch), generator=torch.Generator().manual_seed(seed)).numpy()[:, :k]
        true, now = batch["actions"].numpy()[:, :k], batch["poses"].numpy()[:, -1:]
        err = 1000 * np.linalg.norm(pred[..., :3] - true[..., :3], axis=-1)
        still = 1000 * np.linalg.norm(now[..., :3] - true[..., :3], axis=-1)
        held = np.broadcast_to(now, (*true.shape[:2], now.shape[-1]))
        out[row] = {"windows": len(items), "steps": len({ds.items[n][0] for n in idx}),
                    "position_mm_p50": round(float(np.median(err)), 1),
                    "position_mm_p90": round(float(np.percentile(err, 90)), 1),
                    "hold_still_mm_p50": round(float(np.median(still)), 1),
                    # the chunk's first pose, one control step ahead: whether the policy knows where it is
                    "first_pose_mm_p50": round(float(np.median(err[:, 0])), 1),
                    "hold_still_first_mm_p50": round(float(np.median(still[:, 0])), 1),
                    "rotation_deg_p50": round(float(np.median(_turn(pred, true))), 1),
                    "hold_still_deg_p50": round(float(np.median(_turn(held, true))), 1),
                    "progress_error_p50": round(float(np.median(np.abs(pred[..., 10] - true[..., 10]))), 3),
                    "gripper_wrong": round(float(np.mean((pred[..., 9] > 0.5) != (true[..., 9] > 0.5))), 3)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, required=True, help="a `funcanon datagen` directory")
    ap.add_argument("--ckpt", type=Path, default=DEFAULT_CKPT)
    ap.add_argument("--windows", type=int, default=128)
    ap.add_argument("--by", choices=("verb", "pairing"), default="verb", help="rows: per verb, or per verb, actor "
                    "and object")
    ap.add_argument("--name", default="policy_fit", help="the results' file name (NAME.json)")
    add_output_options(ap, "policy_fit")
    args = ap.parse_args()
    result = {"bench": "policy_fit", "commit": commit(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "checkpoint": str(args.ckpt), "data": str(args.data),
              "rows": args.by, "verbs": fit(load_policy(args.ckpt), args.data, args.windows, by=args.by)}
    (output(args, "policy_fit") / f"{args.name}.json").write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
