"""The `funcanon` command line."""

from __future__ import annotations

import json
import sys
from typing import Annotated, NoReturn

import typer

app = typer.Typer(help="FunCanon: functional object canonicalization for robot manipulation.",
                  no_args_is_help=True, pretty_exceptions_enable=False, add_completion=False)

DEMO_INSTRUCTIONS = (
    "pour water from the teapot into the cup",
    "Stuck red cup into blue cup, then stuck green cup into blue cup.",
    "Pick up the dolomiti bear and put it in the basket, then the apple in the bowl.",
    "Use the watering can to water the plant pot.",
)


def fail(message: str) -> NoReturn:
    """Bad input: one line on stderr, exit code 2."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=2)


def _split_names(text: str | None) -> list[str] | None:
    return None if text is None else [n.strip() for n in text.split(",") if n.strip()]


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
        plan = run(instruction, scene_objects=_split_names(scene), backend=backend)
    except DecomposeError as e:
        fail(str(e))
    for w in plan.warnings:
        typer.echo(f"warning: {w}", err=True)
    typer.echo(json.dumps(plan.to_json_dict(), indent=2))


@app.command()
def demo() -> None:
    """Run the main job end to end in one process (today: decompose a few instructions)."""
    from rich.console import Console

    from funcanon.decompose import decompose as run

    console = Console()
    console.rule("[bold]FunCanon demo: task decomposition (rules backend)")
    for text in DEMO_INSTRUCTIONS:
        plan = run(text)
        console.print(f"[bold]{text}[/bold]")
        for s in plan.steps:
            console.print(f"  {s.step}. {s.action}({s.actor}, {s.object})")
    scene = ["teapot", "cup", "bowl"]
    plan = run("pour water from the kettle into the mug", scene_objects=scene)
    console.print(f"[bold]pour water from the kettle into the mug[/bold]  (scene: {', '.join(scene)})")
    console.print_json(json.dumps(plan.to_json_dict()))


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except KeyboardInterrupt:
        sys.exit(130)
