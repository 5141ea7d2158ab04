"""Reading and writing scenario files: JSON (format_version 1, see CONTRACTS.md) and CommonRoad XML.

The format itself, its check and its translation to and from the domain dataclasses live in
:mod:`scenarios.format` (one pydantic model, from which the published JSON Schema is generated); this module
reads and writes the files.  :func:`save_scenario` writes the canonical form (:func:`scenario_to_dict`): for a
canonical dict (all library and generated files are), ``scenario_to_dict(scenario_from_dict(d)) == d``, and for
every scenario ``scenario_from_dict(scenario_to_dict(s)) == s``; floats survive unchanged because ``json``
writes the shortest repr that reads back to the same float.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .errors import FileFormatError
from .format import FORMAT_VERSION, SCHEMA_PATH, scenario_from_dict, scenario_json_schema, scenario_to_dict
from .model import Scenario

__all__ = [
    "FORMAT_VERSION",
    "SCHEMA_PATH",
    "dumps_pretty",
    "load_scenario",
    "save_scenario",
    "scenario_from_dict",
    "scenario_json_schema",
    "scenario_to_dict",
]


# ------------------------------------------------------------------------------------------------ reading


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario file: ``.json`` (this project's format) or ``.xml`` (CommonRoad 2018b / 2020a).

    Raises
    ------
    ScenarioError
        :class:`FileFormatError` for an unreadable file, otherwise the first problem in its content.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".xml":
        from .commonroad import load_commonroad  # only this branch needs commonroad-io

        return load_commonroad(path)
    if suffix != ".json":
        raise FileFormatError(f"{path}: unknown scenario file type {path.suffix!r}; expected .json or .xml")
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise FileFormatError(f"{path}: cannot read the file ({error.strerror})") from None
    except UnicodeDecodeError as error:
        raise FileFormatError(f"{path}: not UTF-8 text (byte {error.start}: {error.reason})") from None
    try:
        document = json.loads(text)
    except json.JSONDecodeError as error:
        raise FileFormatError(
            f"{path}: not valid JSON: {error.msg} at line {error.lineno} column {error.colno}"
        ) from None
    except RecursionError:
        raise FileFormatError(f"{path}: JSON nested too deeply to be a scenario file") from None
    return scenario_from_dict(document)


def save_scenario(scenario: Scenario, path: str | Path) -> Path:
    """Write ``scenario`` as pretty-printed JSON (2-space indent, short lists on one line); return path."""
    path = Path(path)
    if path.suffix.lower() != ".json":
        raise FileFormatError(f"{path}: scenarios are written as .json, got {path.suffix!r}")
    path.write_text(dumps_pretty(scenario_to_dict(scenario)) + "\n", encoding="utf-8")
    return path


def dumps_pretty(value: Any, width: int = 110) -> str:
    """JSON text with 2-space indentation where a list or object that fits in ``width`` stays on one line."""
    return _pretty(value, 0, width)


def _pretty(value: Any, indent: int, width: int, lead: int = 0) -> str:
    """Format ``value``; its first line starts at column ``indent + lead``, later lines at ``indent``."""
    compact = json.dumps(value, allow_nan=False, separators=(", ", ": "), ensure_ascii=False)
    if not isinstance(value, dict | list) or not value or indent + lead + len(compact) <= width:
        return compact
    inner = " " * (indent + 2)
    if isinstance(value, dict):
        items = []
        for key, item in value.items():
            prefix = f"{json.dumps(key, ensure_ascii=False)}: "
            items.append(inner + prefix + _pretty(item, indent + 2, width, len(prefix)))
        return "{\n" + ",\n".join(items) + "\n" + " " * indent + "}"
    if all(
        not isinstance(item, dict) and not any(isinstance(part, dict | list) for part in item)
        if isinstance(item, list)
        else not isinstance(item, dict)
        for item in value
    ):
        # A list of numbers or of points: fill lines instead of one short item per line.
        lines, line = [], ""
        for item in value:
            text = json.dumps(item, allow_nan=False, separators=(", ", ": "), ensure_ascii=False)
            if line and len(inner) + len(line) + len(text) + 2 > width:
                lines.append(line + ",")
                line = ""
            line = f"{line}, {text}" if line else text
        lines.append(line)
        return "[\n" + "\n".join(inner + text for text in lines) + "\n" + " " * indent + "]"
    items = [inner + _pretty(item, indent + 2, width) for item in value]
    return "[\n" + ",\n".join(items) + "\n" + " " * indent + "]"
