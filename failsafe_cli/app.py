"""The shared Typer application; each ``commands_*`` module registers its commands on it.

Every :class:`~primitives.FailsafeError` that leaves a command (bad input, a missing optional extra) ends the
program with one line ``error: <message>`` on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import sys
from typing import Any, NoReturn

import typer

from primitives import FailsafeError


class _FailsafeTyper(typer.Typer):
    """A Typer app whose entry point turns a :class:`FailsafeError` into one line on stderr and exit status 2."""

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        try:
            return super().__call__(*args, **kwargs)
        except FailsafeError as error:
            typer.echo(f"error: {error}", err=True)
            sys.exit(2)


app = _FailsafeTyper(add_completion=False, no_args_is_help=True, help="Fail-safe trajectories for road vehicles.")


def fail(message: str) -> NoReturn:
    """Print a one-line error to stderr and exit with status 2."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=2)


@app.callback()
def _root() -> None:
    """Fail-safe trajectories for road vehicles: primitives, plans, scenarios, batch runs and a REST service."""
