"""`funcanon stack ...`: the compose file's services as local processes, added to the `funcanon` command line by
this package's entry point."""

from __future__ import annotations

import json
from typing import Annotated

import typer

from funcanon.console import fail

stack_app = typer.Typer(help="The compose file's services as local processes (no Docker needed).",
                        no_args_is_help=True)


@stack_app.command("up")
def stack_up(
    scale: Annotated[list[str] | None, typer.Option(help="SERVICE=N replicas, e.g. policy-worker=2")] = None,
    port_offset: Annotated[int, typer.Option(min=0, max=10000, help="added to every port of the file")] = 0,
) -> None:
    """Start every service of docker-compose.yml in dependency order, each once its dependencies are healthy, with
    the keys of the environment or of .funcanon/keys.env (made there the first time)."""
    import os

    from services.stack import KEYS, StackError, ensure_keys, load, up

    replicas: dict[str, int] = {}
    for item in scale or []:
        name, _, n = item.partition("=")
        if not n.isdigit() or int(n) < 1:
            fail(f"--scale takes SERVICE=N with N >= 1, not '{item}'")
        replicas[name] = int(n)
    try:
        environ, made = ensure_keys(dict(os.environ))
        typer.echo(f"keys: {KEYS}{' (new, mode 0600)' if made else ''}: send FUNCANON_CLIENT_KEY as "
                   "'Authorization: Bearer KEY'; FUNCANON_OPERATOR_KEY for a real robot and the e-stop's reset",
                   err=True)
        services = load(port_offset=port_offset, scale=replicas, environ=environ)
        unknown = set(replicas) - {s.name for s in services}
        if unknown:
            fail(f"--scale names no service of the compose file: {', '.join(sorted(unknown))}")
        up(services, log=lambda m: typer.echo(m, err=True))
    except StackError as e:
        fail(str(e))
    typer.echo(json.dumps({"up": [s.name for s in services], "keys": str(KEYS)}))


@stack_app.command("down")
def stack_down() -> None:
    """Stop what `funcanon stack up` started."""
    from services.stack import down

    typer.echo(json.dumps({"stopped": down(log=lambda m: typer.echo(m, err=True))}))


@stack_app.command("status")
def stack_status() -> None:
    """Which services of the stack run, with their pids."""
    from services.stack import status

    typer.echo(json.dumps(status()))


def register(app: typer.Typer) -> None:
    app.add_typer(stack_app, name="stack")
