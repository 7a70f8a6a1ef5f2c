"""Functional alignment benchmark: accuracy on every procedural family against the ground-truth part labels under
four conditions (as made, rescaled 0.5-2x, 1 mm vertex noise, moved and turned in the input coordinates: IoU of the
accepted points with the part, functional-point error in mm, yaw error in degrees, time); on real meshes from
elsewhere (scans and YCB models, parts labelled by hand in bench/data/real_parts.json), each as given, turned and
shifted, and written Y-up: whether the part is found and its point within tolerance; equivariance on the YCB
meshes; cold-alignment time and memory.

Run: .venv/bin/python -m bench.align [--instances 20] [--only real|families] [--record]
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
from funcanon.align.choice import SINGLE_PARTS
from funcanon.align.frame import frame_for
from funcanon.align.parts import ASYMMETRIC_PARTS
from funcanon.align.surface import Surface
from funcanon.geometry import wrap
from funcanon.objects import APPLIES, CATEGORIES, load_mesh, make_object, normalize
from funcanon.progress import LoggedProgress

CONDITIONS = ("as_made", "rescaled", "noise_1mm", "moved")


WRONG_MM = 25.0  # a handle's or a spout's point this far from the labelled part's is not on it
SURE = 0.5  # a wrong part reported this sure is what callers would act on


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
    confidence: float = 0.0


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
            if not a.frame.found:  # nothing recognised: a miss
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
                            None if err is None else round(float(err), 3), a.frame.symmetric, round(dt, 4),
                            a.frame.confidence))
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


def _wrong(row: dict[str, Any]) -> bool:
    """A wrong part: for a part that serves as one piece (a handle, a spout), a point not on it (WRONG_MM off);
    for a surface, accepted points mostly not the labelled part (IoU under 0.5)."""
    if row["part"] is None:
        return False
    if set(APPLIES[row["category"]][row["verb_role"]]) & set(SINGLE_PARTS):
        return not row["point_error_mm"] <= WRONG_MM
    return row["iou"] < 0.5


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
        line["wrong_part_sure"] = sum(r["confidence"] >= SURE and _wrong(r) for r in sel)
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


REAL_LABELS = ROOT / "bench" / "data" / "real_parts.json"
MESHES = ROOT.parent / "shared" / "meshes"
PART_TASK = {"handle": ("grasp", "passive"), "body": ("grasp", "passive"), "outlet": ("pour", "active"),
             "opening": ("pour", "passive"), "base": ("place", "active"), "top": ("stack", "passive")}
PART_NAMED = {"outlet": "spout"}  # the part the frame must name, where it is not the label's name
TOLERANCE_MM = {"handle": 25.0, "outlet": 20.0}
DEFAULT_TOLERANCE_MM = 20.0
REAL_TURNS = 3


def _file_mesh(path: Path) -> trimesh.Trimesh:
    """The mesh as the file holds it, in its own coordinates (no normalisation)."""
    return load_mesh(path).in_input()


def part_references(mesh: trimesh.Trimesh, boxes: dict[str, list[list[float]]], n: int = 20000
                    ) -> dict[str, np.ndarray]:
    """Each labelled part's reference point: the mean of the surface samples inside its box (file coordinates)."""
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=0)
    out = {}
    for part, (lo, hi) in boxes.items():
        inside = np.all((pts >= lo) & (pts <= hi), axis=1)
        if inside.sum() < 10:
            raise ValueError(f"the box of the {part} holds {int(inside.sum())} of {n} samples: label it again")
        out[part] = pts[inside].mean(axis=0)
    return out


def real_poses(rng: np.random.Generator) -> list[tuple[str, np.ndarray, str]]:
    """(name, transform from the file's coordinates, up axis) of each copy a user could give: as given, turned
    and shifted, and exported Y-up (turned as well)."""
    poses = [("as given", np.eye(4), "z")]
    for k in range(REAL_TURNS):
        t = trimesh.transformations.rotation_matrix(float(rng.uniform(-np.pi, np.pi)), [0, 0, 1])
        t[:3, 3] = [rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(0.0, 0.3)]
        poses.append((f"turned {k + 1}", t, "z"))
    turn = trimesh.transformations.rotation_matrix(float(rng.uniform(-np.pi, np.pi)), [0, 0, 1])
    poses.append(("Y-up", trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]) @ turn, "y"))
    return poses


def run_real(labels: Path = REAL_LABELS, root: Path = MESHES) -> list[dict[str, Any]]:
    """One row per (mesh, part, pose): found, the part named, confidence, the point's error, within tolerance."""
    spec = json.loads(labels.read_text())["meshes"]
    rows: list[dict[str, Any]] = []
    for rel, entry in spec.items():
        path = root / rel
        if not path.is_file():
            continue
        mesh = _file_mesh(path)
        refs = part_references(mesh, entry["parts"])
        for pose, t, up in real_poses(np.random.default_rng(len(rows))):
            m = mesh.copy().apply_transform(t)
            nm = normalize(m, f"{rel}-{pose}", up=up)
            for part, ref in refs.items():
                verb, role = PART_TASK[part]
                t0 = time.perf_counter()
                try:
                    f = align_detailed(nm, verb, role, entry["category"]).frame
                except AlignError as e:
                    rows.append({"mesh": rel, "part": part, "pose": pose, "found": False, "named": None,
                                 "confidence": 0.0, "error_mm": None, "ok": False, "error": str(e)})
                    continue
                err = float(np.linalg.norm(np.array(f.functional_point) - trimesh.transform_points(ref[None], t)[0]))
                named = f.part == PART_NAMED.get(part, part)
                tol = TOLERANCE_MM.get(part, DEFAULT_TOLERANCE_MM)
                ok = bool(f.found and named and err * 1000 <= tol)
                rows.append({"mesh": rel, "part": part, "pose": pose, "found": f.found, "named": f.part,
                             "fallback": f.fallback, "confidence": f.confidence, "error_mm": round(err * 1000, 1),
                             "tolerance_mm": tol, "ok": ok, "wrong_part_sure": (not ok) and f.confidence >= SURE,
                             "seconds": round(time.perf_counter() - t0, 3)})
    return rows


def summarise_real(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per (mesh, part): poses within tolerance, the error's median and the confidence's; in all: the share."""
    lines = []
    for mesh, part in sorted({(r["mesh"], r["part"]) for r in rows}):
        sel = [r for r in rows if (r["mesh"], r["part"]) == (mesh, part)]
        errs = [r["error_mm"] for r in sel if r["error_mm"] is not None]
        lines.append({"mesh": mesh, "part": part, "n": len(sel), "ok": sum(r["ok"] for r in sel),
                      "named": sorted({str(r["named"]) for r in sel}),
                      "error_mm_median": round(float(np.median(errs)), 1) if errs else None,
                      "confidence_median": round(float(np.median([r["confidence"] for r in sel])), 3),
                      "wrong_part_sure": sum(bool(r.get("wrong_part_sure")) for r in sel)})
    n = len(rows)
    return {"rows": n, "ok": sum(r["ok"] for r in rows), "ok_share": round(sum(r["ok"] for r in rows) / max(n, 1), 3),
            "wrong_part_sure": sum(bool(r.get("wrong_part_sure")) for r in rows), "lines": lines}


def show_labels(out: Path, labels: Path = REAL_LABELS, root: Path = MESHES) -> list[Path]:
    """A PNG per labelled mesh: its surface from the top and two sides, each part's samples in colour and its
    reference point as a cross, to check the labels by eye."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for rel, entry in json.loads(labels.read_text())["meshes"].items():
        if not (root / rel).is_file():
            continue
        mesh = _file_mesh(root / rel)
        pts, _ = trimesh.sample.sample_surface(mesh, 20000, seed=0)
        refs = part_references(mesh, entry["parts"])
        fig, axes = plt.subplots(1, 3, figsize=(15, 5))
        for ax, (i, j, title) in zip(axes, [(0, 1, "top (x, y)"), (0, 2, "side (x, z)"), (1, 2, "side (y, z)")],
                                     strict=True):
            ax.scatter(pts[:, i], pts[:, j], s=0.2, c="0.7")
            for part, (lo, hi) in entry["parts"].items():
                inside = np.all((pts >= lo) & (pts <= hi), axis=1)
                ax.scatter(pts[inside, i], pts[inside, j], s=0.5, label=part)
                ax.plot(refs[part][i], refs[part][j], "kx", ms=10)
            ax.set_aspect("equal")
            ax.set_title(title)
        axes[0].legend(markerscale=10)
        fig.suptitle(rel)
        path = out / f"labels_{rel.split('/')[-2]}.png"
        fig.savefig(path, dpi=60)
        plt.close(fig)
        written.append(path)
    return written


def real_table(summary: dict[str, Any]) -> str:
    lines = ["| mesh | part | named | within tolerance | error mm (median) | confidence (median) | wrong and sure |",
             "|---|---|---|---|---|---|---|"]
    for s in summary["lines"]:
        lines.append(f"| {s['mesh'].split('/')[-2]} | {s['part']} | {', '.join(s['named'])} | {s['ok']} / {s['n']} | "
                     f"{s['error_mm_median']} | {s['confidence_median']} | {s['wrong_part_sure']} |")
    return "\n".join(lines)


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
    ap.add_argument("--only", choices=("real", "families"), default=None, help="run one table only")
    ap.add_argument("--show-labels", action="store_true", help="draw the real meshes' hand labels and stop")
    add_output_options(ap, "align")
    args = ap.parse_args()
    args.out = output(args, "align")
    if args.show_labels:
        print("\n".join(str(p) for p in show_labels(args.out)))
        return
    t0 = time.time()
    rows: list[dict[str, Any]] = []
    if args.only != "real":
        with LoggedProgress(transient=False) as progress:
            task = progress.add_task("aligning", total=len(CATEGORIES) * args.instances)
            rows = run_families(args.instances, args.workers, progress=lambda: progress.advance(task))
        (args.out / "align_rows.json").write_text(json.dumps(rows) + "\n")
    summary = summarise(rows)
    real_rows = run_real() if args.only != "families" and MESHES.is_dir() else []
    real = summarise_real(real_rows)
    if real_rows:
        (args.out / "align_real_rows.json").write_text(json.dumps(real_rows) + "\n")
    ycb = ycb_equivariance(YCB) if YCB.is_dir() and args.only is None else []
    timing = [cold(None)] + ([cold(next(YCB.glob("YcbMustardBottle/textured*.obj")))] if YCB.is_dir() else [])
    failing = [s for s in summary if not (s["meets_iou"] and s["meets_yaw"])]
    result = {"bench": "align", "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "commit": commit(),
              "instances_per_family": args.instances if rows else 0, "wall_s": round(time.time() - t0, 1),
              "lines": len(summary), "lines_missing_target": len(failing),
              "wrong_part_sure": sum(s["wrong_part_sure"] for s in summary), "summary": summary,
              "real": real, "ycb_equivariance": ycb, "cold_alignment": timing}
    (args.out / "align.json").write_text(json.dumps(result, indent=1) + "\n")
    md = [f"# Functional alignment benchmark ({result['date']}, {result['commit']})", "",
          f"{args.instances} instances per family; {len(summary)} lines, {len(failing)} miss a target "
          "(IoU >= 0.6; yaw median <= 10 deg and p95 <= 20 deg where asymmetric); "
          f"{result['wrong_part_sure']} alignments report a wrong part (a handle's or a spout's point > "
          f"{WRONG_MM:.0f} mm off it; a surface's IoU < 0.5) with confidence >= {SURE}.", "",
          "## Real meshes (parts labelled by hand: bench/data/real_parts.json)", "",
          f"{real['ok']} of {real['rows']} (mesh, part, pose) within tolerance ({real['ok_share']:.0%}); "
          f"{real['wrong_part_sure']} wrong with confidence >= {SURE}.", "", real_table(real), "",
          "## Cold alignment", "", "```", json.dumps(timing, indent=1), "```", "",
          "## YCB equivariance (no part labels: the frame must move with the object)", "",
          "```", json.dumps(ycb, indent=1), "```", "", "## Procedural families", "", table(summary)]
    (args.out / "align.md").write_text("\n".join(md) + "\n")
    print(f"{len(summary)} lines, {len(failing)} miss a target; real meshes {real['ok']} of {real['rows']} within "
          f"tolerance, {real['wrong_part_sure']} wrong and sure; written to {args.out}/align.md")
    for s in failing:
        print("  miss:", s["category"], s["verb_role"], s["condition"], "iou", s["iou_median"],
              "yaw", s["yaw_error_deg_median"], s["yaw_error_deg_p95"])
    for r in real_rows:
        if not r["ok"]:
            print("  real miss:", r["mesh"].split("/")[-2], r["part"], r["pose"], r["named"], r["error_mm"],
                  r["confidence"], r.get("error", ""))


if __name__ == "__main__":
    main()
