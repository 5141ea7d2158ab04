"""Tasks for the worker-process tests, importable by the workers (the parent's sys.path is theirs)."""

from __future__ import annotations

import sys


def is_loaded(module: str) -> bool:
    """Whether ``module`` was imported in this (worker) process."""
    return module in sys.modules
