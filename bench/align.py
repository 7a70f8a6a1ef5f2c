"""Functional alignment benchmark (issue 3): accuracy on every procedural family under rescaling, noise and
new yaw conventions, equivariance on the real YCB meshes, and cold-alignment time and memory.

Run: .venv/bin/python bench/align.py [--instances 20] ; writes bench/results/align.json and align.md
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from funcanon.bench.align import run_families, summarise, ycb_equivariance  # noqa: E402
from funcanon.objects import CATEGORIES  # noqa: E402
from funcanon.progress import LoggedProgress  # noqa: E402

YCB = ROOT.parent / "shared" / "meshes" / "ycb"


def cold(mesh: Path | None) -> dict:
    """Cold timing in a fresh process, so nothing is cached and memory is that of one alignment."""
    arg = repr(str(mesh)) if mesh else "None"
    code = ("import json,sys; from pathlib import Path; from funcanon.bench.align import cold_timing; "
            f"p={arg}; print(json.dumps(cold_timing(Path(p) if p else None)))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def table(summary: list[dict]) -> str:
    lines = ["| category | verb/role | condition | n | IoU med | v err mm | yaw med | yaw p95 | ok |",
             "|---|---|---|---|---|---|---|---|---|"]
    for s in summary:
        ok = "yes" if s["meets_iou"] and s["meets_yaw"] else "**no**"
        lines.append(f"| {s['category']} | {s['verb_role']} | {s['condition']} | {s['n']} | {s['iou_median']} | "
                     f"{s['point_error_mm_median']} | {s['yaw_error_deg_median'] if s['asymmetric'] else 'sym'} | "
                     f"{s['yaw_error_deg_p95'] if s['asymmetric'] else '-'} | {ok} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--instances", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results")
    args = ap.parse_args()
    t0 = time.time()
    with LoggedProgress(transient=False) as progress:
        task = progress.add_task("aligning", total=len(CATEGORIES) * args.instances)
        rows = run_families(args.instances, args.workers, progress=lambda: progress.advance(task))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "align_rows.json").write_text(json.dumps(rows) + "\n")
    summary = summarise(rows)
    ycb = ycb_equivariance(YCB) if YCB.is_dir() else []
    timing = [cold(None)] + ([cold(next(YCB.glob("YcbMustardBottle/textured*.obj")))] if YCB.is_dir() else [])
    failing = [s for s in summary if not (s["meets_iou"] and s["meets_yaw"])]
    result = {"bench": "align", "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "instances_per_family": args.instances, "wall_s": round(time.time() - t0, 1),
              "lines": len(summary), "lines_missing_target": len(failing), "summary": summary,
              "ycb_equivariance": ycb, "cold_alignment": timing}
    (args.out / "align.json").write_text(json.dumps(result, indent=1) + "\n")
    md = [f"# Functional alignment benchmark ({result['date']})", "",
          f"{args.instances} instances per family; {len(summary)} lines, {len(failing)} miss a target "
          "(IoU >= 0.6; yaw median <= 10 deg and p95 <= 20 deg where asymmetric).", "",
          "## Cold alignment", "", "```", json.dumps(timing, indent=1), "```", "",
          "## YCB equivariance (no part labels: the frame must move with the object)", "",
          "```", json.dumps(ycb, indent=1), "```", "", "## Procedural families", "", table(summary)]
    (args.out / "align.md").write_text("\n".join(md) + "\n")
    print(f"{len(summary)} lines, {len(failing)} miss a target; written to {args.out}/align.md")
    for s in failing:
        print("  miss:", s["category"], s["verb_role"], s["condition"], "iou", s["iou_median"],
              "yaw", s["yaw_error_deg_median"], s["yaw_error_deg_p95"])


if __name__ == "__main__":
    main()
