"""The shared Typer application; each ``commands_*`` module registers its commands on it."""

from __future__ import annotations

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Fail-safe trajectories for road vehicles.")


def fail(message: str) -> None:
    """Print a one-line error to stderr and exit with status 2."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=2)


@app.callback()
def _root() -> None:
    """Fail-safe trajectories for road vehicles: primitives, plans, scenarios, batch runs and a REST service."""
