"""Reading and writing scenarios: JSON (format_version 1, see CONTRACTS.md) and CommonRoad XML.

A JSON document is checked in three steps, and the first problem found is raised as ONE
:class:`~scenarios.errors.ScenarioError` whose message starts with the field path:

1. every number must be finite (Python's ``json`` accepts ``NaN`` and ``Infinity``; the schema cannot tell);
2. the published JSON Schema ``scenarios/schema/scenario.schema.json`` (structure, types, ranges, names);
3. the dataclasses of :mod:`scenarios.model` (strictly increasing times, valid polygons, unique ids).

:func:`scenario_to_dict` writes the *canonical* form: optional fields at their defaults are left out, numbers
are floats, a vehicle built from a preset is written as ``{"preset": name, <fields that differ>}``.  For a
canonical dict (all library and generated files are), ``scenario_to_dict(scenario_from_dict(d)) == d``, and
for every scenario ``scenario_from_dict(scenario_to_dict(s)) == s``; floats survive unchanged because ``json``
writes the shortest repr that reads back to the same float.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import fields
from functools import cache
from pathlib import Path
from typing import Any

import jsonschema

from primitives import PrimitiveError, State, VehicleParams

from .errors import (
    FileFormatError,
    FormatVersionError,
    InvalidValueError,
    MissingFieldError,
    ScenarioError,
    UnknownFieldError,
    UnknownPresetError,
    UnknownShapeError,
)
from .model import Circle, Obstacle, ObstacleState, Polygon, Rectangle, Road, Scenario, Shape

FORMAT_VERSION = 1
SCHEMA_PATH = Path(__file__).with_name("schema") / "scenario.schema.json"
VEHICLE_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(VehicleParams))
STATE_FIELDS: tuple[str, ...] = ("x", "y", "psi", "v", "yaw_rate")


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
    try:
        document = json.loads(text)
    except json.JSONDecodeError as error:
        raise FileFormatError(
            f"{path}: not valid JSON: {error.msg} at line {error.lineno} column {error.colno}"
        ) from None
    return scenario_from_dict(document)


def scenario_from_dict(document: Mapping[str, Any]) -> Scenario:
    """Build a :class:`Scenario` from a JSON-like dict in the CONTRACTS.md format (``format_version`` 1)."""
    if not isinstance(document, Mapping):
        raise InvalidValueError(f"a scenario must be a JSON object, got {type(document).__name__}")
    _require_finite_numbers(document, "")
    _validate_against_schema(document)
    vehicle, preset = _vehicle_from_dict(document["vehicle"])
    state_values = document["initial_state"]
    try:
        initial_state = State(**{name: float(state_values[name]) for name in STATE_FIELDS})
    except PrimitiveError as error:
        raise _scenario_error(error, "initial_state") from None
    obstacles = []
    for index, item in enumerate(document.get("obstacles", ())):
        try:
            obstacles.append(_obstacle_from_dict(item))
        except ScenarioError as error:
            raise error.under(f"obstacles[{index}]") from None
    road = None
    if "road" in document:
        try:
            road = Road(tuple(document["road"]["drivable_area"]))
        except ScenarioError as error:
            raise error.under("road") from None
    return Scenario(
        name=document["name"],
        vehicle=vehicle,
        initial_state=initial_state,
        obstacles=tuple(obstacles),
        road=road,
        description=document.get("description", ""),
        expected=dict(document["expected"]) if "expected" in document else None,
        source=document.get("source", ""),
        vehicle_preset=preset,
    )


def _vehicle_from_dict(values: Mapping[str, Any]) -> tuple[VehicleParams, str | None]:
    overrides = {name: float(values[name]) for name in VEHICLE_FIELDS if name in values}
    preset = values.get("preset")
    try:
        if preset is None:
            return VehicleParams(**overrides), None
        return VehicleParams.preset(preset, **overrides), preset
    except PrimitiveError as error:
        raise _scenario_error(error, "vehicle") from None


def _scenario_error(error: PrimitiveError, prefix: str) -> ScenarioError:
    """A primitives error about a scenario's vehicle or start state, as a ScenarioError under ``prefix``."""
    located = error.under(prefix)
    return InvalidValueError(str(located), located.field, limit=located.limit, value=located.value)


def _shape_from_dict(values: Mapping[str, Any]) -> Shape:
    kind = values["type"]
    if kind == "rectangle":
        return Rectangle(float(values["length"]), float(values["width"]))
    if kind == "circle":
        return Circle(float(values["radius"]))
    if kind == "polygon":
        return Polygon(tuple((float(x), float(y)) for x, y in values["points"]))
    raise UnknownShapeError(
        f"type must be one of rectangle, circle, polygon, got {kind!r}",
        "type",
        limit=["rectangle", "circle", "polygon"],
        value=kind,
    )


def _obstacle_from_dict(values: Mapping[str, Any]) -> Obstacle:
    try:
        shape = _shape_from_dict(values["shape"])
    except ScenarioError as error:
        raise error.under("shape") from None
    states = []
    for index, item in enumerate(values.get("states", ())):
        try:
            states.append(ObstacleState(*(float(item[name]) for name in ("t", "x", "y", "psi"))))
        except ScenarioError as error:
            raise error.under(f"states[{index}]") from None
    return Obstacle(values["id"], shape, tuple(states), bool(values.get("hold_last", False)))


def _require_finite_numbers(value: Any, path: str) -> None:
    """Raise :class:`InvalidValueError` at the first NaN or infinite number (depth first, document order)."""
    if isinstance(value, float):
        if not math.isfinite(value):
            raise InvalidValueError(
                f"{path or 'value'} must be finite, got {value!r}", path, limit="finite", value=value
            )
    elif isinstance(value, Mapping):
        for key, item in value.items():
            _require_finite_numbers(item, f"{path}.{key}" if path else str(key))
    elif isinstance(value, list | tuple):
        for index, item in enumerate(value):
            _require_finite_numbers(item, f"{path}[{index}]")


# -------------------------------------------------------------------------------------------------- schema


@cache
def scenario_schema() -> dict[str, Any]:
    """The published JSON Schema (draft 2020-12) of the scenario file, as a dict."""
    return json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))


@cache
def _validator() -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator(scenario_schema())


def _json_path(parts) -> str:
    path = ""
    for part in parts:
        path += f"[{part}]" if isinstance(part, int) else (f".{part}" if path else str(part))
    return path


def _validate_against_schema(document: Mapping[str, Any]) -> None:
    """Validate ``document`` against the schema; raise the best-matching error as one ScenarioError."""
    error = jsonschema.exceptions.best_match(_validator().iter_errors(document))
    if error is None:
        return
    # best_match descends into anyOf/oneOf contexts itself; if/then errors already carry the inner path.
    raise _translate(error)


def _translate(error: jsonschema.ValidationError) -> ScenarioError:
    """Turn a jsonschema error into a ScenarioError whose message reads like the dataclasses' messages."""
    path = _json_path(error.absolute_path)
    where = path or "scenario"
    schema = error.schema if isinstance(error.schema, Mapping) else {}
    unit = schema.get("x-unit", "")
    unit_text = f" {unit}" if unit else ""
    value = error.instance
    if error.validator == "required":
        missing = next(name for name in error.validator_value if name not in value)
        field_path = f"{path}.{missing}" if path else missing
        hint = "; give all VehicleParams fields or a preset" if path == "vehicle" else ""
        return MissingFieldError(f"{field_path} is missing (required field{hint})", field_path, limit="required")
    if error.validator == "additionalProperties":
        known = list(schema.get("properties", {}))
        extra = sorted(set(value) - set(known))
        return UnknownFieldError(
            f"{where}: unknown field(s) {extra}; valid fields: {', '.join(known)}",
            f"{path}.{extra[0]}" if path else extra[0],
            limit=known,
            value=value[extra[0]],
        )
    if error.validator == "exclusiveMinimum":
        return InvalidValueError(
            f"{where} must be > {error.validator_value}{unit_text}, got {value!r}",
            path,
            limit=f"> {error.validator_value}",
            value=value,
        )
    if error.validator == "minimum":
        return InvalidValueError(
            f"{where} must be >= {error.validator_value}{unit_text}, got {value!r}",
            path,
            limit=f">= {error.validator_value}",
            value=value,
        )
    if error.validator in ("enum", "const"):
        options = error.validator_value if error.validator == "enum" else [error.validator_value]
        text = f"{where} must be one of {', '.join(map(repr, options))}, got {value!r}"
        if path.endswith("shape.type"):
            return UnknownShapeError(text, path, limit=list(options), value=value)
        if path == "vehicle.preset":
            return UnknownPresetError(text, field=path, limit=list(options), value=value)
        if path == "format_version":
            return FormatVersionError(
                f"format_version must be {FORMAT_VERSION}, got {value!r}", path, limit=FORMAT_VERSION, value=value
            )
        return InvalidValueError(text, path, limit=list(options), value=value)
    if error.validator == "type":
        expected = error.validator_value
        unit_note = f" [{unit}]" if unit else ""
        return InvalidValueError(
            f"{where} must be of type {expected}{unit_note}, got {value!r}", path, limit=expected, value=value
        )
    if error.validator in ("minItems", "maxItems"):
        relation = "at least" if error.validator == "minItems" else "at most"
        items = schema.get("x-item-name", "items")
        return InvalidValueError(
            f"{where} must have {relation} {error.validator_value} {items}, got {len(value)}",
            path,
            limit=f"{'>=' if error.validator == 'minItems' else '<='} {error.validator_value} {items}",
            value=len(value),
        )
    if error.validator == "minLength":
        return InvalidValueError(
            f"{where} must be a non-empty string, got {value!r}", path, limit="non-empty string", value=value
        )
    return InvalidValueError(f"{where}: {error.message}", path, value=value)


# ------------------------------------------------------------------------------------------------ writing


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """The canonical JSON-ready dict of ``scenario`` (format_version 1; defaults left out)."""
    document: dict[str, Any] = {"format_version": FORMAT_VERSION, "name": scenario.name}
    if scenario.description:
        document["description"] = scenario.description
    if scenario.expected is not None:
        document["expected"] = dict(scenario.expected)
    if scenario.source:
        document["source"] = scenario.source
    document["vehicle"] = _vehicle_to_dict(scenario.vehicle, scenario.vehicle_preset)
    state = scenario.initial_state
    document["initial_state"] = {name: float(getattr(state, name)) for name in STATE_FIELDS}
    if scenario.obstacles:
        document["obstacles"] = [_obstacle_to_dict(obstacle) for obstacle in scenario.obstacles]
    if scenario.road is not None:
        document["road"] = {"drivable_area": [_polygon_to_json(rings) for rings in scenario.road.drivable_area]}
    return document


def _vehicle_to_dict(vehicle: VehicleParams, preset: str | None) -> dict[str, Any]:
    values = vehicle.to_dict()
    if preset is None:
        return {name: float(values[name]) for name in VEHICLE_FIELDS}
    reference = VehicleParams.preset(preset).to_dict()
    return {
        "preset": preset,
        **{name: float(values[name]) for name in VEHICLE_FIELDS if values[name] != reference[name]},
    }


def _shape_to_dict(shape: Shape) -> dict[str, Any]:
    if isinstance(shape, Rectangle):
        return {"type": "rectangle", "length": shape.length, "width": shape.width}
    if isinstance(shape, Circle):
        return {"type": "circle", "radius": shape.radius}
    return {"type": "polygon", "points": [[x, y] for x, y in shape.points]}


def _obstacle_to_dict(obstacle: Obstacle) -> dict[str, Any]:
    item: dict[str, Any] = {"id": obstacle.id, "shape": _shape_to_dict(obstacle.shape)}
    if obstacle.states:
        item["states"] = [{"t": s.t, "x": s.x, "y": s.y, "psi": s.psi} for s in obstacle.states]
    if obstacle.hold_last:
        item["hold_last"] = True
    return item


def _polygon_to_json(rings) -> list:
    as_lists = [[[x, y] for x, y in ring] for ring in rings]
    # A polygon without holes is a plain ring (the CONTRACTS.md example); with holes, a list of rings.
    return as_lists[0] if len(as_lists) == 1 else as_lists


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
