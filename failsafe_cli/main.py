"""The ``failsafe`` command line."""

from __future__ import annotations

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Fail-safe trajectories for road vehicles.")


@app.callback()
def main() -> None:
    """Fail-safe trajectories for road vehicles."""
