"""What every command of the `funcanon` command line shares, the groups other packages add included: bad input
as one line on stderr and exit code 2, and comma-separated lists."""

from __future__ import annotations

from typing import NoReturn

import typer


def fail(message: str) -> NoReturn:
    """Bad input: one line on stderr, exit code 2."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=2)


def split_names(text: str | None) -> list[str] | None:
    """"a, b,c" -> ["a", "b", "c"]; None stays None."""
    return None if text is None else [n.strip() for n in text.split(",") if n.strip()]
