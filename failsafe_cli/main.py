"""The ``failsafe`` command line: ``failsafe --help`` lists the commands."""

from __future__ import annotations

import importlib
import pkgutil

import failsafe_cli

from .app import app

# Every module failsafe_cli/commands_*.py registers its commands on ``app`` when imported.
for _module in pkgutil.iter_modules(failsafe_cli.__path__):
    if _module.name.startswith("commands_"):
        importlib.import_module(f"failsafe_cli.{_module.name}")

__all__ = ["app"]

if __name__ == "__main__":
    app()
