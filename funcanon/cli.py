"""The `funcanon` command line."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from funcanon.console import fail, split_names
from funcanon.policy.config import DEFAULT_CKPT

app = typer.Typer(help="FunCanon: functional object canonicalization for robot manipulation.",
                  no_args_is_help=True, pretty_exceptions_enable=False, add_completion=False)

DEMO_INSTRUCTIONS = (
    "pour water from the teapot into the cup",
    "Stuck red cup into blue cup, then stuck green cup into blue cup.",
    "Pick up the dolomiti bear and put it in the basket, then the apple in the bowl.",
    "Use the watering can to water the plant pot.",
)


objects_app = typer.Typer(help="Procedural object families with part labels.", no_args_is_help=True)
app.add_typer(objects_app, name="objects")


sim_app = typer.Typer(help="The PyBullet benchmark: tasks, the scripted expert.", no_args_is_help=True)
app.add_typer(sim_app, name="sim")


@app.command()
def decompose(
    instruction: Annotated[str, typer.Argument(help="the instruction, e.g. 'pour water from the teapot into the cup'")],
    scene: Annotated[str | None, typer.Option(help="comma-separated names of the objects in the scene")] = None,
    backend: Annotated[str, typer.Option(help="rules (offline, default) or llm (FUNCANON_LLM_BASE_URL)")] = "rules",
) -> None:
    """Decompose an instruction into actor-verb-object steps; prints the plan JSON."""
    from funcanon.decompose import DecomposeError
    from funcanon.decompose import decompose as run

    try:
        plan = run(instruction, scene_objects=split_names(scene), backend=backend)
    except DecomposeError as e:
        fail(str(e))
    for w in plan.warnings:
        typer.echo(f"warning: {w}", err=True)
    typer.echo(json.dumps(plan.to_json_dict(), indent=2))


@objects_app.command("list")
def objects_list(as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False) -> None:
    """The procedural families and the (verb, role) pairs each one serves."""
    from funcanon.objects import APPLIES, CATEGORIES

    if as_json:
        typer.echo(json.dumps({c: sorted(APPLIES[c]) for c in CATEGORIES}, indent=2))
        return
    for c in CATEGORIES:
        typer.echo(f"{c:14s} {', '.join(sorted(APPLIES[c]))}")


@objects_app.command("make")
def objects_make(
    category: Annotated[str, typer.Argument(help="a family from `funcanon objects list`")],
    out: Annotated[Path, typer.Option(help="mesh file to write (.obj, .stl, .ply, .glb, .off)")],
    seed: Annotated[int, typer.Option(help="instance number")] = 0,
) -> None:
    """Make one instance: the mesh, and OUT.parts.json with its part label per face."""
    from funcanon.objects import FORMATS, make_object

    if out.suffix.lstrip(".").lower() not in FORMATS:
        fail(f"unsupported output format '{out.suffix}': use one of {', '.join('.' + f for f in FORMATS)}")
    try:
        obj = make_object(category, seed)
    except ValueError as e:
        fail(str(e))
    side = obj.save(out)
    typer.echo(json.dumps({"mesh": str(out), "sidecar": str(side), "category": category, "seed": seed,
                           "faces": len(obj.mesh.faces), "yaw_convention": obj.yaw_convention}))


@app.command()
def align(
    mesh: Annotated[Path, typer.Argument(help="mesh file: OBJ, STL, PLY, GLB/GLTF or OFF")],
    action: Annotated[str, typer.Option(help="verb: grasp, place, insert, pour, water, stack, lift, push")],
    role: Annotated[str, typer.Option(help="active or passive")],
    category: Annotated[str | None, typer.Option(help="object category (for the VLM and the report)")] = None,
    to: Annotated[Path | None, typer.Option("--to", help="a target mesh: also print alignment_yaw")] = None,
    features: Annotated[str, typer.Option(help="geometric or dinov2 (FUNCANON_DINOV2_PATH)")] = "geometric",
    classifier: Annotated[str, typer.Option(help="rules or vlm (FUNCANON_VLM_BASE_URL)")] = "rules",
    mode: Annotated[str, typer.Option(help="functional or geom-only")] = "functional",
    preview: Annotated[Path | None, typer.Option(help="write a PNG of the regions and the frame")] = None,
    up: Annotated[str | None, typer.Option(help="the file's up axis: z (default) or y (many modelling tools; "
                                                "glTF's default)")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print the frame as JSON")] = False,
) -> None:
    """The functional frame of a mesh for (action, role), in the mesh file's coordinates; `found` and `confidence`
    say whether the part that serves was recognised and how sure that is."""
    from funcanon.align import AlignError, align_detailed
    from funcanon.align.frame import alignment_yaw
    from funcanon.align.preview import preview_png
    from funcanon.chat import ChatUnavailable

    kw: dict[str, Any] = {"features": features, "classifier": classifier, "mode": mode, "up": up}
    try:
        a = align_detailed(mesh, action, role, category, **kw)
        out = a.frame.model_dump()
        if to is not None:
            b = align_detailed(to, action, role, category, **kw)
            out["target"] = b.frame.model_dump()
            out["alignment_yaw"] = round(alignment_yaw(a.frame.yaw, b.frame.yaw), 6)
    except (AlignError, ChatUnavailable) as e:
        fail(str(e))
    if preview is not None:
        preview.parent.mkdir(parents=True, exist_ok=True)
        preview.write_bytes(preview_png(a))
    if as_json:
        typer.echo(json.dumps(out, indent=2))
        return
    f = a.frame
    served = f"{f.part} (confidence {f.confidence:.2f}{', a fallback' if f.fallback else ''})" \
        if f.found else "no part found: the footprint's frame"
    typer.echo(f"{mesh.name}: {action}/{role} -> {served}; functional point {f.functional_point}; "
               f"yaw {f.yaw:.4f} rad{' (symmetric)' if f.symmetric else ''}")
    if to is not None:
        typer.echo(f"alignment yaw onto {to.name}: {out['alignment_yaw']:.4f} rad")
    if preview is not None:
        typer.echo(f"preview: {preview}")


def _check_episode(task: str, level: str, record: Path | None) -> None:
    """Exit 2 with one line on an unknown task or level, or a video name that is not a GIF."""
    from funcanon.sim import splits
    from funcanon.sim.tasks import TASKS

    if task not in TASKS:
        fail(f"unknown task '{task}': choose one of {', '.join(TASKS)}")
    if level not in splits.LEVELS:
        fail(f"unknown level '{level}': choose one of {', '.join(splits.LEVELS)}")
    if record is not None and record.suffix.lower() != ".gif":
        fail(f"episodes are recorded as animated GIF: use a .gif path, not '{record.name}'")


def _user_objects(task: str, level: str, given: dict[str, tuple[Path | None, str | None]]) -> dict[str, Any]:
    """A user's meshes for the task's roles (--actor-mesh is A, --object-mesh B), loaded for the sim; exit 2 with
    one line on a mesh that cannot be loaded, a missing or unknown category, or two objects of one category."""
    from funcanon.objects import MeshError
    from funcanon.sim import splits
    from funcanon.sim.tasks import ROLES, check_role
    from funcanon.sim.user_objects import user_object

    objects = {}
    for (which, (mesh, category)), role in zip(given.items(), ROLES[task], strict=True):
        if mesh is None:
            if category is not None:
                fail(f"--{which}-category needs --{which}-mesh")
            continue
        if category is None:
            fail(f"--{which}-mesh needs --{which}-category (what the object is, e.g. kettle)")
        try:
            objects[role] = user_object(mesh, category)
            check_role(task, role, objects[role])
        except (MeshError, ValueError) as e:
            fail(f"--{which}-mesh {mesh}: {e}")
    if len({o.category for o in objects.values()}) < len(objects):
        fail("--actor-mesh and --object-mesh need different categories")
    _check_frames(task, level, objects, {role: which for which, role in zip(given, ROLES[task], strict=True)})
    for role in set(ROLES[task]) - set(objects):
        clash = {c for c, _ in splits.choices(task, role, level, "test")} & {o.category for o in objects.values()}
        if clash:
            fail(f"the scene's {role} can be a {clash.pop()} at {level} level: give your object another category")
    return objects


def _check_frames(task: str, level: str, objects: dict[str, Any], flags: dict[str, str]) -> None:
    """Exit 2 with one line where the aligner finds no part of a user's mesh for a step of the task's plan (the
    policy needs a frame on it for every step it takes part in)."""
    from funcanon.align import AlignError, align
    from funcanon.decompose import decompose
    from funcanon.rollout.episode import INSTRUCTIONS
    from funcanon.sim import splits
    from funcanon.sim.tasks import ROLES

    names = {role: objects[role].category if role in objects else splits.choices(task, role, level, "test")[0][0]
             for role in ROLES[task]}
    plan = decompose(INSTRUCTIONS[task].format(**names), scene_objects=list(names.values())).steps
    for role, obj in objects.items():
        for step in plan:
            side = "active" if step.actor == obj.category else "passive" if step.object == obj.category else None
            if side is None:
                continue
            try:
                f = align(obj.mesh, step.action, side, obj.category)
            except AlignError as e:
                fail(f"--{flags[role]}-mesh: {e}")
            if not f.found:
                fail(f"--{flags[role]}-mesh: no part of this {obj.category} serves ({step.action}, {side}), which "
                     f"the step {step.action}({step.actor}, {step.object}) needs")


@sim_app.command("expert")
def sim_expert(
    task: Annotated[str, typer.Option(help="put_in, pour or water")],
    level: Annotated[str, typer.Option(help="pose, instance or category")] = "pose",
    episodes: Annotated[int, typer.Option(min=1, help="how many episodes")] = 10,
    seed: Annotated[int, typer.Option(help="seed of the first episode (then seed+1, ...)")] = 0,
    split: Annotated[str, typer.Option(help="instances from the train or test split")] = "test",
    record: Annotated[Path | None, typer.Option(help="write the first episode as an animated GIF")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Run the scripted expert as an oracle: proves a task variant solvable, and shows it (--record)."""
    import time

    from funcanon.progress import LoggedProgress
    from funcanon.sim import splits
    from funcanon.sim.tasks import run_episode, subtask_rates

    _check_episode(task, level, record)
    if split not in splits.SPLITS:
        fail(f"unknown split '{split}': choose train or test")
    t0 = time.perf_counter()
    results = []
    with LoggedProgress() as bar:
        job = bar.add_task(f"{task}/{level}", total=episodes)
        for k in range(episodes):
            results.append(run_episode(task, level, seed + k, split, record=record if k == 0 else None))
            bar.advance(job)
    rates = subtask_rates([r.subtask_success for r in results])
    out = {"task": task, "level": level, "episodes": episodes,
           "success_rate": round(sum(r.success for r in results) / episodes, 4), "subtask_success_rate": rates,
           "seconds": round(time.perf_counter() - t0, 2)}
    if as_json:
        typer.echo(json.dumps(out))
        return
    typer.echo(f"{task} at {level} level ({split} split), {episodes} episodes: success {out['success_rate']:.0%}, "
               f"Sub1-SR {rates[0]:.0%}, Sub2-SR {rates[1]:.0%}, "
               f"{out['seconds']} s")
    for r in results:
        if not r.success:
            typer.echo(f"  seed {r.seed} failed: sub-tasks {r.subtask_success}, instances {r.instances}")
    if record is not None:
        typer.echo(f"video: {record}")


@app.command()
def datagen(
    out: Annotated[Path, typer.Option(help="the data set's directory (an interrupted run continues there)")],
    tasks: Annotated[str, typer.Option(help="comma-separated tasks")] = "put_in,pour,water",
    base_demos: Annotated[int, typer.Option(min=1, help="expert demonstrations per task, on base instances")] = 10,
    per_demo: Annotated[int, typer.Option(min=0, help="transfers per base demonstration and level")] = 2,
    split: Annotated[str, typer.Option(help="target instances from this split (train for training data)")] = "train",
    frames: Annotated[str, typer.Option(help="functional, raw or geom-only")] = "functional",
    monolithic: Annotated[bool, typer.Option(help="store each task as one trajectory (no AVO steps)")] = False,
    seed: Annotated[int, typer.Option(help="seed of the whole run")] = 0,
    aim: Annotated[int, typer.Option(min=0, help="replays again where a transferred pour missed, moved against "
                                                 "the miss (and raised where it knocked its target)")] = 2,
    centre_mm: Annotated[float, typer.Option(min=0, help="... and where a pour that succeeded landed further than "
                                                         "this from the centre of the target's opening")] = 15.0,
    push_mm: Annotated[float, typer.Option(min=0, help="DART: push the arm off what is commanded now and then, "
                                                       "this far (std per axis; 0: never)")] = 0.0,
    push_deg: Annotated[float, typer.Option(min=0, help="... and turned this much")] = 0.0,
    base_categories: Annotated[str | None, typer.Option(help="ROLE=CATEGORY,...: the expert's demonstrations on "
                                                             "these categories (instance 0) instead of the tasks' "
                                                             "base instances, e.g. actor=kettle,target=cup")] = None,
    workers: Annotated[int, typer.Option(min=1, help="processes")] = 2,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Build the augmented training set: expert demonstrations on base instances, transferred through frames to
    the split's instances and categories, validated by open-loop replay in the sim."""
    import time

    from funcanon.datagen import Settings, generate, summary, validate
    from funcanon.progress import LoggedProgress

    pairs = [p.partition("=") for p in split_names(base_categories) or []]
    if any(not role or not sep or not category for role, sep, category in pairs):
        fail(f"--base-categories takes ROLE=CATEGORY pairs, not '{base_categories}'")
    settings = Settings(split_names(tasks) or [], base_demos, per_demo, split, frames, monolithic, seed, aim=aim,
                        centre_m=centre_mm / 1000, push_m=push_mm / 1000, push_deg=push_deg,
                        base_categories={role.strip(): category.strip() for role, _, category in pairs})
    try:
        validate(settings)
    except ValueError as e:
        fail(str(e))
    t0 = time.perf_counter()
    with LoggedProgress() as bar:
        job = bar.add_task("datagen", total=None)

        def progress(done: int, total: int) -> None:
            bar.update(job, completed=done, total=total)

        try:
            index = generate(settings, out, workers, progress)
        except ValueError as e:
            fail(str(e))
    result = {"out": str(out), "frames": frames, "monolithic": monolithic, **summary(index),
              "seconds": round(time.perf_counter() - t0, 1)}
    if as_json:
        typer.echo(json.dumps(result))
        return
    typer.echo(f"{result['episodes']} validated episodes of {result['jobs']} in {out} ({result['seconds']} s)")
    for key, row in result["levels"].items():
        typer.echo(f"  {key:18s} {row['validated']:4d} / {row['jobs']:4d}  ({row['success_rate']:.0%})")


@app.command()
def train(
    data: Annotated[list[Path], typer.Option(help="a `funcanon datagen` directory; repeat to train on several")],
    out: Annotated[Path, typer.Option(help="checkpoint directory (an interrupted run continues there)")],
    steps: Annotated[int, typer.Option(min=1, help="optimiser steps")] = 4000,
    seed: Annotated[int, typer.Option(help="seed of the run")] = 0,
    device: Annotated[str | None, typer.Option(help="cpu or cuda (default: cuda when present)")] = None,
    settings: Annotated[list[str] | None, typer.Option("--set", help="KEY=VALUE: a PolicyConfig field other than "
                                                       "its default (e.g. pose_noise_m=0.005, down_dims=64,128); "
                                                       "repeat for more")] = None,
) -> None:
    """Train FuncDiffuser on a data set: progress bar with the loss, resumable checkpoints, a loss-curve PNG."""
    from rich.progress import BarColumn, TextColumn, TimeRemainingColumn

    from funcanon.policy.config import PolicyConfig
    from funcanon.policy.dataset import DataError, read_index
    from funcanon.policy.train import train as run
    from funcanon.progress import LoggedProgress

    if device not in (None, "cpu", "cuda"):
        fail(f"unknown device '{device}': choose cpu or cuda")
    try:
        config = PolicyConfig().with_settings(settings or [])
        for d in data:  # before the progress bar, so that a wrong directory gets one line
            read_index(d)
    except ValueError as e:  # DataError is one
        fail(str(e))
    columns = (TextColumn("train"), BarColumn(), TextColumn("{task.completed}/{task.total} loss {task.fields[loss]}"),
               TimeRemainingColumn())
    with LoggedProgress(*columns, transient=False) as bar:
        job = bar.add_task("train", total=steps, loss="-")

        def progress(step: int, total: int, loss: float) -> None:
            bar.update(job, completed=step, loss=f"{loss:.4f}")

        try:
            path = run(data, out, steps, seed, config=config, device=device, progress=progress)
        except DataError as e:
            fail(str(e))
    typer.echo(f"policy: {path}  (loss curve: {out / 'loss.png'})")


@app.command("compile")
def compile_policy(
    ckpt: Annotated[Path | None, typer.Option(help="model.pt [default: the project's default checkpoint]")] = None,
    cache_dir: Annotated[Path | None, typer.Option(help="where packages go [default: $FUNCANON_COMPILED_DIR, else "
                                                        "~/.cache/funcanon/compiled]")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Compile a checkpoint's sampling loop ahead of time (AOTInductor; a C++ compiler, and about 10 minutes on 2
    cores): one package for one chunk at a time, one for batches. `eval`, the benches and the policy workers then
    sample through them, faster on a CPU and the same to about 1e-6."""
    ckpt = ckpt or DEFAULT_CKPT
    if not ckpt.is_file():
        fail(f"no checkpoint at {ckpt}")
    from funcanon.policy.checkpoint import CheckpointError
    from funcanon.policy.compiled import CompileError, compile_checkpoint

    def progress(kind: str) -> None:
        typer.echo(f"compiling the {kind} package of {ckpt} (minutes)...", err=True)

    try:
        report = compile_checkpoint(ckpt, cache_dir, progress)
    except (CheckpointError, CompileError) as e:
        fail(str(e))
    if as_json:
        typer.echo(json.dumps(report))
        return
    for p in report["packages"]:
        typer.echo(f"{p['kind']} (batches {p['batches'][0]}-{p['batches'][1]}): {p['package']}  "
                   f"({p['compile_seconds']} s; largest difference from the eager model {p['max_abs_diff']:.1e})")


@app.command("eval")
def evaluate(
    task: Annotated[str, typer.Option(help="put_in, pour or water")],
    level: Annotated[str, typer.Option(help="pose, instance or category")] = "pose",
    episodes: Annotated[int, typer.Option(min=1, help="episodes per seed")] = 25,
    seeds: Annotated[int, typer.Option(min=1, help="how many seeds (each runs `episodes` episodes)")] = 3,
    ckpt: Annotated[Path | None, typer.Option(help="policy checkpoint (model.pt); default: the project's")] = None,
    tracker: Annotated[str, typer.Option(help="ground_truth or depth")] = "ground_truth",
    noise_mm: Annotated[float, typer.Option(min=0, help="tracker position noise (mm, ground_truth)")] = 0.0,
    noise_deg: Annotated[float, typer.Option(min=0, help="tracker rotation noise (deg, ground_truth)")] = 0.0,
    filter_window: Annotated[int, typer.Option(min=1, help="readings each tracked pose is the mean of (1: none)")] = 10,
    grasp_attempts: Annotated[int, typer.Option(min=1, help="grasps per step where the fingers close on nothing "
                                                       "(1: the paper's protocol)")] = 1,
    frames: Annotated[str, typer.Option(help="the frames the policy was trained in")] = "functional",
    record: Annotated[Path | None, typer.Option(help="write the first episode as an animated GIF")] = None,
    actor_mesh: Annotated[Path | None, typer.Option(help="your mesh (metres, z up) for the task's A")] = None,
    actor_category: Annotated[str | None, typer.Option(help="the category of --actor-mesh")] = None,
    object_mesh: Annotated[Path | None, typer.Option(help="your mesh (metres, z up) for the task's B")] = None,
    object_category: Annotated[str | None, typer.Option(help="the category of --object-mesh")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Run the policy closed loop in the sim and report its success (mean and std over seeds). A is what acts in
    the task's last step (put_in: the object; pour, water: the vessel poured from), B what it acts on."""
    from funcanon.progress import LoggedProgress
    from funcanon.sim.tasks import subtask_rates
    from funcanon.transfer import VARIANTS

    _check_episode(task, level, record)
    if tracker not in ("ground_truth", "depth"):
        fail(f"unknown tracker '{tracker}': choose ground_truth or depth")
    if frames not in VARIANTS:
        fail(f"unknown frames '{frames}': choose one of {', '.join(VARIANTS)}")
    given = {"actor": (actor_mesh, actor_category), "object": (object_mesh, object_category)}
    replace = _user_objects(task, level, given)
    if ckpt is not None and not ckpt.is_file():  # before the policy's imports, which take seconds
        fail(f"no checkpoint at {ckpt}")
    from funcanon.policy.checkpoint import CheckpointError
    from funcanon.policy.compiled import frozen_policy
    from funcanon.rollout.episode import run_policy_episode

    try:
        model = frozen_policy(ckpt or DEFAULT_CKPT)  # sampled as the policy workers serve it
    except CheckpointError as e:
        fail(str(e) if ckpt else f"{e}: train one with `funcanon train` or pass --ckpt")
    rates, results = [], []
    with LoggedProgress() as bar:
        job = bar.add_task(f"{task}/{level}", total=episodes * seeds)
        for s in range(seeds):
            batch = []
            for k in range(episodes):
                r = run_policy_episode(model, task, level, 1000 * s + k, "test", tracker, noise_mm / 1000, noise_deg,
                                       frames, record if (s, k) == (0, 0) else None, replace,
                                       filter_window=filter_window, grasp_attempts=grasp_attempts)
                batch.append(r)
                bar.advance(job)
            rates.append(sum(r.success for r in batch) / episodes)
            results += batch
    mean, std = float(np.mean(rates)), float(np.std(rates))
    sub = subtask_rates([r.subtask_success for r in results])
    failures = sorted({r.failure for r in results if r.failure})
    regrasped = sum(r.regrasps > 0 for r in results)  # episodes where a grasp ran again
    if as_json:
        typer.echo(json.dumps({"task": task, "level": level, "episodes": episodes * seeds,
                               "success_rate_mean": round(mean, 4), "success_rate_std": round(std, 4),
                               "subtask_success_rate": sub, "failures": failures,
                               "regrasped": regrasped}))
        return
    typer.echo(f"{task} at {level} level: success {mean:.0%} ± {std:.0%} over {seeds} seeds of {episodes}; "
               f"Sub1-SR {sub[0]:.0%}, Sub2-SR {sub[1]:.0%}" + (f"; {regrasped} regrasped" if regrasped else ""))
    for f in failures:
        typer.echo(f"  failure: {f}")


@app.command()
def demo(out: Annotated[Path, typer.Option(help="where the demo writes its pictures")] = Path("out/demo")) -> None:
    """Run the main job end to end in one process: decompose instructions, align the objects of a plan through
    their functional frames (preview PNGs), the scripted expert in the sim (GIFs), the whole pipeline on a pour
    with the default policy (a GIF), and the batcher the policy service is built on."""
    from rich.console import Console
    from rich.table import Table

    from funcanon.align import align_detailed
    from funcanon.align.frame import alignment_yaw
    from funcanon.align.preview import preview_png
    from funcanon.decompose import decompose as run
    from funcanon.objects import make_object, normalize

    console = Console(width=max(Console().width, 130))
    console.rule("[bold]1. Task decomposition (rules backend)")
    for text in DEMO_INSTRUCTIONS:
        plan = run(text)
        console.print(f"[bold]{text}[/bold]")
        for s in plan.steps:
            console.print(f"  {s.step}. {s.action}({s.actor}, {s.object})")
    scene = ["teapot", "cup", "bowl"]
    plan = run("pour water from the kettle into the mug", scene_objects=scene)
    console.print(f"[bold]pour water from the kettle into the mug[/bold]  (scene: {', '.join(scene)})")
    console.print_json(json.dumps(plan.to_json_dict()))

    console.rule("[bold]2. Functional alignment of the plan's objects")
    out.mkdir(parents=True, exist_ok=True)
    table = Table("object", "verb/role", "part", "functional point (m)", "yaw (deg)", "preview")
    frames = {}
    for category, seed, verb, role in (("teapot", 1, "grasp", "passive"), ("teapot", 1, "pour", "active"),
                                       ("kettle", 4, "pour", "active"), ("cup", 2, "pour", "passive")):
        obj = make_object(category, seed)
        a = align_detailed(normalize(obj.mesh.copy(), f"{category}-{seed}"), verb, role, category)
        png = out / f"{category.replace(' ', '_')}_{seed}_{verb}_{role}.png"
        png.write_bytes(preview_png(a))
        f = a.frame
        frames[(category, verb, role)] = f
        table.add_row(f"{category} #{seed}", f"{verb}/{role}", str(f.part),
                      "(" + ", ".join(f"{x:+.3f}" for x in f.functional_point) + ")",
                      "symmetric" if f.symmetric else f"{np.degrees(f.yaw):.1f}", str(png))
    console.print(table)
    yaw = alignment_yaw(frames[("teapot", "pour", "active")].yaw, frames[("kettle", "pour", "active")].yaw)
    console.print(f"A pour demonstrated with the teapot transfers to the kettle by turning it "
                  f"{np.degrees(yaw):.1f} deg about z (spout onto spout).")
    console.print(f"Pictures: {out}/*.png")

    console.rule("[bold]3. Simulation: the scripted expert at work (PyBullet, Franka Panda)")
    from funcanon.sim.tasks import run_episode

    for task in ("put_in", "pour"):
        episode = run_episode(task, "pose", seed=3, record=out / f"{task}_expert.gif")
        console.print(f"{task}, pose level, seed 3: sub-tasks {episode.subtask_success}, {episode.sim_steps} "
                      f"physics steps, {episode.seconds:.1f} s; video: {out / f'{task}_expert.gif'}")

    console.rule("[bold]4. The whole pipeline: instruction -> plan -> frames -> FuncDiffuser, closed loop -> sim")
    from funcanon.policy.checkpoint import CheckpointError
    from funcanon.policy.compiled import frozen_policy
    from funcanon.rollout.episode import INSTRUCTIONS, run_policy_episode

    try:
        model = frozen_policy(DEFAULT_CKPT)  # as the policy workers serve it
    except CheckpointError as e:
        console.print(f"[red]{e}[/red]: make one with `funcanon datagen` and `funcanon train` (see the README)")
        return
    console.print(f"instruction: {INSTRUCTIONS['pour'].format(actor='mug', target='bowl')}; policy: {DEFAULT_CKPT}, "
                  + ("sampled through its compiled packages" if model.compiled else
                     "its UNet frozen (`funcanon compile` makes sampling about twice as fast)"))
    seed = 5  # one episode; the README gives the policy's success rates over many
    video = out / f"pour_policy_{seed}.gif"
    r = run_policy_episode(model, "pour", "pose", seed=seed, record=video)
    for st in r.steps:
        console.print(f"  {st['step']}. {st['action']}({st['actor']}, {st['object']}): {st['chunks']} chunks, "
                      f"{st['seconds']} s simulated, {'ok' if st['ok'] else 'failed'}")
    console.print(f"pour, seed {seed}: {'success' if r.success else 'failure: ' + str(r.failure)}; "
                  f"{r.seconds:.1f} s; video: {video}")
    _demo_serving(console, model, out)


def _demo_serving(console: Any, model: Any, out: Path) -> None:
    """Demo step 5: concurrent callers answered in batches by the in-process batcher the services build on."""
    import asyncio
    import time

    from funcanon.objects import load_mesh, make_object
    from funcanon.policy.batching import LocalBatcher
    from funcanon.policy.inference import BatchedPolicy, ChunkRequest, CloudCache, MeshRegistry

    console.rule("[bold]5. Serving: many callers, one batched forward pass (the in-process batcher)")
    path = out / "bowl.obj"
    make_object("bowl", 0).mesh.export(path)
    registry = MeshRegistry()
    key = registry.add(load_mesh(path))
    policy = BatchedPolicy(model, CloudCache(registry, "functional", model.config.n_points))
    pose = np.tile([0.0, 0.0, 0.25, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0], (model.config.obs_horizon, 1))

    async def callers(n: int) -> float:
        async with LocalBatcher(policy) as batcher:
            t0 = time.perf_counter()
            await asyncio.gather(*[batcher.predict(ChunkRequest(pose, "grasp", key, seed=k), 60) for k in range(n)])
            return time.perf_counter() - t0

    asyncio.run(callers(1))  # aligns the bowl once
    policy.batch_sizes.clear()
    one, many = asyncio.run(callers(1)), asyncio.run(callers(32))
    sizes = ", ".join(f"{n} x {size}" for size, n in sorted(policy.batch_sizes.items()) if size > 1)
    console.print(f"one request alone: {one * 1000:.0f} ms; 32 concurrent requests: {many * 1000:.0f} ms in all, "
                  f"in forward passes of {sizes} requests. The policy service does the same across processes "
                  f"over a Redis Stream (`python -m services.policy`, README: Policy serving).")


def _plugins() -> None:
    """The command groups other packages of this distribution add (entry points `funcanon.cli`): `funcanon bench`
    from the benchmarks, `funcanon stack` from the services. The library itself imports neither."""
    from importlib.metadata import entry_points

    for ep in entry_points(group="funcanon.cli"):
        try:
            ep.load()(app)
        except Exception as e:  # a broken group must not take the library's commands with it
            print(f"warning: the '{ep.name}' commands are unavailable: {type(e).__name__}: {e}", file=sys.stderr)


_plugins()


def main() -> None:
    """Console-script entry point. Bad input on the command line itself (an unknown option, a value outside its
    range) gets one line and exit code 2, as the commands' own checks do (`fail`), not click's usage box."""
    try:
        code = app(standalone_mode=False)
    except KeyboardInterrupt:
        sys.exit(130)
    except typer.Abort:
        sys.exit(1)
    except typer.TyperException as e:  # click's usage errors (typer carries its own click)
        if type(e).__name__ != "NoArgsIsHelpError":  # a group called bare has printed its help
            typer.echo(f"error: {getattr(e, 'format_message', e.__str__)()}", err=True)
        sys.exit(int(getattr(e, "exit_code", 2)))
    sys.exit(code if isinstance(code, int) else 0)
