"""The shared Typer application; each ``commands_*`` module registers its commands on it.

Every :class:`~primitives.FailsafeError` that leaves a command (bad input, a missing optional extra) ends the
program with one line ``error: <message>`` on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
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


def check_output_file(path: Path, option: str, suffixes: tuple[str, ...] | None = None) -> None:
    """Exit with a one-line error unless ``path`` can be written as a file (checked before any work)."""
    if suffixes is not None and path.suffix.lower() not in suffixes:
        fail(f"{option} {path}: the file name must end in {' or '.join(suffixes)}, got {path.suffix or 'none'!r}")
    if path.is_dir():
        fail(f"{option} {path} is a directory; give a file name")
    parent = path.parent
    if not parent.is_dir():
        fail(f"{option} {path}: the folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        fail(f"{option} {path}: not writable")


def check_output_dir(path: Path, option: str) -> None:
    """Exit with a one-line error unless ``path`` is or can be made a writable directory."""
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        fail(f"{option} {path}: {existing} exists and is not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        fail(f"{option} {path}: {existing} is not writable")
    try:  # access() says yes to root; only making the folder tells
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        fail(f"{option} {path}: cannot create the folder ({error.strerror})")


def write_file(path: Path, text: str, option: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (a temporary file renamed into place)."""
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        temporary.write_text(text, encoding="utf-8")
        os.replace(temporary, path)
    except OSError as error:
        temporary.unlink(missing_ok=True)
        fail(f"{option} {path}: cannot write ({error.strerror})")
