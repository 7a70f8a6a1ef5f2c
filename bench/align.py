"""Functional alignment benchmark (issue 3): accuracy on every procedural family against the ground-truth part labels
under four conditions (as made, rescaled 0.5-2x, 1 mm vertex noise, moved and turned in the input coordinates: IoU
of the accepted points with the part, functional-point error in mm, yaw error in degrees, time), equivariance on
the real YCB meshes, and cold-alignment time and memory.

Run: .venv/bin/python -m bench.align [--instances 20] [--record]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from bench.stamp import ROOT, add_output_options, commit, output
from funcanon.align import AlignError, align_detailed
from funcanon.align.frame import frame_for
from funcanon.align.parts import ASYMMETRIC_PARTS
from funcanon.align.surface import Surface
from funcanon.geometry import wrap
from funcanon.objects import APPLIES, CATEGORIES, load_mesh, make_object, normalize
from funcanon.progress import LoggedProgress

CONDITIONS = ("as_made", "rescaled", "noise_1mm", "moved")


@dataclass
class Row:
    category: str
    seed: int
    condition: str
    verb_role: str
    part: str | None
    iou: float
    point_error_mm: float
    yaw_error_deg: float | None  # None where the ground truth is symmetric
    predicted_symmetric: bool
    seconds: float


def _gt_frame(s: Surface, labels: np.ndarray, gt: list[str], verb_role: str, axis: np.ndarray, radius: float
              ) -> tuple[np.ndarray, float | None]:
    """Ground-truth v_o and heading: the aligner's frame rules (`frame_for`: DESIGN.md's, and a place's clearance
    of an overhang) applied to the labelled points instead of the recognised ones."""
    mask = np.isin(labels, gt)
    asym = {p: s.points[labels == p] for p in ASYMMETRIC_PARTS if p not in gt}
    fr = frame_for(verb_role, s.points, s.normals, s.covered, mask, axis, radius, asym, gt[0] if len(gt) == 1 else None)
    return fr.point, None if fr.symmetric else fr.yaw


def _perturb(mesh: trimesh.Trimesh, axis: np.ndarray, condition: str, rng: np.random.Generator
             ) -> tuple[trimesh.Trimesh, np.ndarray, np.ndarray]:
    """The mesh as a user would give it, its body axis in the normalised frame, and the input transform."""
    m = mesh.copy()
    transform = np.eye(4)
    if condition == "rescaled":
        s = float(rng.choice([rng.uniform(0.5, 0.8), rng.uniform(1.25, 2.0)]))
        m.apply_scale(s)
        axis = axis * s
    elif condition == "noise_1mm":
        m.vertices = m.vertices + rng.normal(0.0, 0.001, m.vertices.shape)
    elif condition == "moved":
        transform = trimesh.transformations.rotation_matrix(float(rng.uniform(-np.pi, np.pi)), [0, 0, 1])
        transform[:3, 3] = [rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0, 0.5)]
        m.apply_transform(transform)
    return m, axis, transform


def run_instance(category: str, seed: int, n_points: int = 3000) -> list[Row]:
    """Every (verb, role) and condition for one instance."""
    obj = make_object(category, seed)
    rng = np.random.default_rng(seed + 1000)
    rows = []
    for condition in CONDITIONS:
        mesh, axis, transform = _perturb(obj.mesh, np.array(obj.axis_xy), condition, rng)
        nm = normalize(mesh, f"{category}-{seed}-{condition}")
        for vr, gt in APPLIES[category].items():
            verb, role = vr.split("/")
            t0 = time.perf_counter()
            try:
                a = align_detailed(nm, verb, role, category, n_points=n_points)
            except AlignError:  # nothing recognised: a miss, counted as such
                rows.append(Row(category, seed, condition, vr, None, 0.0, float("nan"), 180.0, False,
                                round(time.perf_counter() - t0, 4)))
                continue
            dt = time.perf_counter() - t0
            s = a.surface
            # ground truth in the normalised frame of this input (labels follow the faces)
            labels = obj.labels[s.faces]
            gt_mask = np.isin(labels, gt)
            iou = float((gt_mask & a.accepted).sum() / max((gt_mask | a.accepted).sum(), 1))
            # the body axis: as built -> as given (transform) -> this input's normalised frame
            to_norm = np.linalg.inv(nm.to_input) @ transform
            axis_norm = trimesh.transform_points(np.array([[*axis, 0.0]]), to_norm)[0, :2]
            body_r = float(np.median(np.linalg.norm(s.points[labels == "body", :2] - axis_norm, axis=1))) \
                if (labels == "body").any() else s.size / 2
            v_gt, yaw_gt = _gt_frame(s, labels, gt, vr, axis_norm, body_r)
            err = None
            if yaw_gt is not None:
                err = 180.0 if a.frame.symmetric else abs(np.degrees(wrap(a.yaw_norm - yaw_gt)))
            rows.append(Row(category, seed, condition, vr, a.frame.part, round(iou, 4),
                            round(float(np.linalg.norm(a.point_norm - v_gt)) * 1000, 2),
                            None if err is None else round(float(err), 3), a.frame.symmetric, round(dt, 4)))
    return rows


def _job(args: tuple[str, int]) -> list[dict[str, Any]]:
    return [asdict(r) for r in run_instance(*args)]


def run_families(instances: int = 20, workers: int = 2, categories: tuple[str, ...] = CATEGORIES,
                 progress: Any = None) -> list[dict[str, Any]]:
    jobs = [(c, s) for c in categories for s in range(instances)]
    rows: list[dict[str, Any]] = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for out in pool.map(_job, jobs):
            rows.extend(out)
            if progress:
                progress()
    return rows


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One line per (category, verb/role, condition): medians, yaw p95 and whether the targets are met."""
    out = []
    keys = sorted({(r["category"], r["verb_role"], r["condition"]) for r in rows})
    for cat, vr, cond in keys:
        sel = [r for r in rows if (r["category"], r["verb_role"], r["condition"]) == (cat, vr, cond)]
        found = [r for r in sel if r["part"] is not None]
        asym = sum(r["yaw_error_deg"] is not None for r in found) >= 0.5 * max(len(found), 1)
        yaws = [r["yaw_error_deg"] for r in sel if r["yaw_error_deg"] is not None]
        line: dict[str, Any] = {
            "category": cat, "verb_role": vr, "condition": cond, "n": len(sel),
            "iou_median": round(float(np.median([r["iou"] for r in sel])), 3),
            "point_error_mm_median": round(float(np.nanmedian([r["point_error_mm"] for r in sel])), 2),
            "not_found": sum(r["part"] is None for r in sel),
            "asymmetric": asym,
            "yaw_error_deg_median": round(float(np.median(yaws)), 2) if asym else None,
            "yaw_error_deg_p95": round(float(np.percentile(yaws, 95)), 2) if asym else None,
            "seconds_median": round(float(np.median([r["seconds"] for r in sel])), 4),
        }
        line["meets_iou"] = line["iou_median"] >= 0.6
        line["meets_yaw"] = (not asym) or (line["yaw_error_deg_median"] <= 10 and line["yaw_error_deg_p95"] <= 20)
        out.append(line)
    return out


def ycb_equivariance(folder: Path, trials: int = 4) -> list[dict[str, Any]]:
    """Real meshes have no part labels: align each one as given and moved/turned/rescaled, and check that the
    functional point and heading move with the object."""
    rows: list[dict[str, Any]] = []
    verb_roles = [("grasp", "passive"), ("place", "active"), ("stack", "passive"), ("pour", "active")]
    for obj_dir in sorted(p for p in folder.iterdir() if p.is_dir()):
        meshes = sorted(obj_dir.glob("textured*.obj"))
        if not meshes:
            continue
        base = load_mesh(meshes[0])
        rng = np.random.default_rng(0)
        for verb, role in verb_roles:
            try:
                ref = align_detailed(base, verb, role, obj_dir.name)
            except ValueError as e:
                rows.append({"object": obj_dir.name, "verb_role": f"{verb}/{role}", "error": str(e)})
                continue
            p_err, y_err, missed = [], [], 0
            for _ in range(trials):
                yaw = float(rng.uniform(-np.pi, np.pi))
                t = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
                t[:3, 3] = [rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), 0.2]
                m = base.mesh.copy()
                m.apply_transform(base.to_input)
                m.apply_transform(t)
                moved = normalize(m, f"{obj_dir.name}-moved")
                try:
                    a = align_detailed(moved, verb, role, obj_dir.name)
                except ValueError:
                    missed += 1
                    continue
                expect = trimesh.transform_points(np.array([ref.frame.functional_point]), t)[0]
                p_err.append(float(np.linalg.norm(np.array(a.frame.functional_point) - expect)) * 1000)
                if not ref.frame.symmetric:
                    y_err.append(abs(np.degrees(wrap(a.frame.yaw - ref.frame.yaw - yaw))))
            rows.append({"object": obj_dir.name, "verb_role": f"{verb}/{role}", "part": ref.frame.part,
                         "symmetric": ref.frame.symmetric, "faces": len(base.mesh.faces),
                         "moved_copies": trials, "moved_copies_not_found": missed,
                         "point_shift_error_mm_median": round(float(np.median(p_err)), 2) if p_err else None,
                         "yaw_shift_error_deg_median": round(float(np.median(y_err)), 2) if y_err else None,
                         "seconds": round(sum(ref.timings.values()), 3)})
    return rows


def cold_timing(mesh_path: Path | None = None, faces: int = 20000) -> dict[str, Any]:
    """One cold alignment (fresh process state: no cached analysis) of a mesh of up to `faces` faces."""
    import resource

    if mesh_path is not None:
        nm = load_mesh(mesh_path)
    else:
        m = make_object("kettle", 0).mesh
        while len(m.faces) < faces:  # the first subdivision past `faces`: a conservative size
            m = m.subdivide()
        nm = normalize(m, "kettle-dense")
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    a = align_detailed(nm, "grasp", "passive")
    total = time.perf_counter() - t0
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"mesh": str(mesh_path.name if mesh_path else "kettle (subdivided)"), "faces": len(nm.mesh.faces),
            "total_s": round(total, 3), **{k: round(v, 4) for k, v in a.timings.items()},
            "peak_rss_mb": round(rss1 / 1024, 1), "rss_after_imports_mb": round(rss0 / 1024, 1),
            "cpu_count": os.cpu_count()}


YCB = ROOT.parent / "shared" / "meshes" / "ycb"


def cold(mesh: Path | None) -> dict:
    """Cold timing in a fresh process, so nothing is cached and memory is that of one alignment."""
    arg = repr(str(mesh)) if mesh else "None"
    code = ("import json,sys; from pathlib import Path; from bench.align import cold_timing; "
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
    add_output_options(ap, "align")
    args = ap.parse_args()
    args.out = output(args, "align")
    t0 = time.time()
    with LoggedProgress(transient=False) as progress:
        task = progress.add_task("aligning", total=len(CATEGORIES) * args.instances)
        rows = run_families(args.instances, args.workers, progress=lambda: progress.advance(task))
    (args.out / "align_rows.json").write_text(json.dumps(rows) + "\n")
    summary = summarise(rows)
    ycb = ycb_equivariance(YCB) if YCB.is_dir() else []
    timing = [cold(None)] + ([cold(next(YCB.glob("YcbMustardBottle/textured*.obj")))] if YCB.is_dir() else [])
    failing = [s for s in summary if not (s["meets_iou"] and s["meets_yaw"])]
    result = {"bench": "align", "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "commit": commit(),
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
