"""The hand-made scenario library: readable JSON files in ``scenarios/library/``.

Each file's ``description`` says what the scene is and what a good fail-safe answer looks like, and its
``expected`` block states that answer in a checkable form (see :class:`scenarios.model.Scenario`).
The file name is the scenario name plus ``.json``.
"""

from __future__ import annotations

from pathlib import Path

from .io import load_scenario
from .model import Scenario

LIBRARY_DIR = Path(__file__).with_name("library")


def library_paths() -> list[Path]:
    """Paths of all library files, sorted by name."""
    return sorted(LIBRARY_DIR.glob("*.json"))


def load_library() -> dict[str, Scenario]:
    """All library scenarios, keyed by scenario name (in file-name order)."""
    scenarios: dict[str, Scenario] = {}
    for path in library_paths():
        scenario = load_scenario(path)
        scenarios[scenario.name] = scenario
    return scenarios
