"""JSON scenario files: library, schema, exact round trips, one clear error per bad file."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys

import jsonschema
import pytest
import shapely
import shapely.affinity

from primitives import PRESET_NAMES, FailsafeError, VehicleParams
from primitives.params import VEHICLE_RANGES
from scenarios import (
    library_paths,
    load_library,
    load_scenario,
    save_scenario,
    scenario_from_dict,
    scenario_to_dict,
)
from scenarios.errors import (
    DuplicateIdError,
    FileFormatError,
    FormatVersionError,
    InvalidGeometryError,
    InvalidValueError,
    MissingFieldError,
    TimeOrderError,
    UnknownFieldError,
    UnknownPresetError,
    UnknownShapeError,
)
from scenarios.format import scenario_json_schema, schema_text
from scenarios.io import SCHEMA_PATH

CONTRACTS_EXAMPLE = {
    "format_version": 1,
    "name": "stopped-car-ahead",
    "vehicle": {"preset": "bmw_320i"},
    "initial_state": {"x": 0, "y": 0, "psi": 0, "v": 16.0, "yaw_rate": 0.0},
    "obstacles": [
        {
            "id": "car-1",
            "shape": {"type": "rectangle", "length": 4.5, "width": 1.8},
            "states": [{"t": 0.0, "x": 30, "y": 0, "psi": 0}, {"t": 3.0, "x": 36, "y": 0, "psi": 0}],
        },
        {"id": "wall", "shape": {"type": "polygon", "points": [[10, 4], [40, 4], [40, 5], [10, 5]]}},
        {
            "id": "pedestrian",
            "shape": {"type": "circle", "radius": 0.3},
            "states": [{"t": 0, "x": 9, "y": 3, "psi": 0}],
        },
    ],
    "road": {"drivable_area": [[[-10, -5], [100, -5], [100, 5], [-10, 5]]]},
}

REQUIRED_COVERAGE = [
    "stopped-car-ahead",
    "pedestrian-stepping-out",
    "cut-in-braking",
    "oncoming-in-curve",
    "cross-traffic-intersection",
    "narrow-street-parked-cars",
    "obstacle-field",
    "highway-stopped-traffic",
    "walking-speed-parking",
    "turning-left-crosswalk",
    "friction-limit-start",
    "boxed-in-no-escape",
]


@pytest.fixture(scope="module")
def schema_validator():
    schema = json.loads(SCHEMA_PATH.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


@pytest.fixture(scope="module")
def library():
    return load_library()


# ------------------------------------------------------------------------------------------- library


def test_library_has_the_required_scenarios(library):
    assert len(library_paths()) >= 20
    assert set(REQUIRED_COVERAGE) <= set(library)
    assert any(s.expected["status"] == "impact_minimized" for s in library.values())


@pytest.mark.parametrize("path", library_paths(), ids=lambda p: p.stem)
def test_library_file_is_valid_readable_and_round_trips(path, schema_validator):
    document = json.loads(path.read_text())
    schema_validator.validate(document)
    scenario = load_scenario(path)
    assert scenario.name == path.stem
    assert scenario.description and scenario.expected["status"] in ("collision_free", "impact_minimized")
    assert scenario_to_dict(scenario) == document
    assert scenario_from_dict(scenario_to_dict(scenario)) == scenario
    # Pretty-printed with 2-space indentation, as written by save_scenario.
    assert path.read_text().startswith('{\n  "format_version": 1,')


@pytest.mark.parametrize("path", library_paths(), ids=lambda p: p.stem)
def test_library_start_is_admissible(path):
    scenario = load_scenario(path)
    state, vehicle = scenario.initial_state, scenario.vehicle
    assert abs(state.yaw_rate) * state.v <= 3.0 + 1e-9
    assert abs(state.yaw_rate) <= state.v * 0.2
    for obstacle in scenario.obstacles:
        polygon = obstacle.world_polygon_at(0.0)
        if polygon is not None:
            assert polygon.distance(_ego_box(state, vehicle)) > 0.0, obstacle.id
    if scenario.road is not None:
        assert scenario.road.geometry.contains(_ego_box(state, vehicle))


def _ego_box(state, vehicle):
    box = shapely.box(-vehicle.length / 2, -vehicle.width / 2, vehicle.length / 2, vehicle.width / 2)
    return shapely.affinity.translate(shapely.affinity.rotate(box, state.psi, use_radians=True), state.x, state.y)


def test_library_vehicle_forms_round_trip(library):
    wet = library["wet-road-stopped-car"]
    assert wet.vehicle == VehicleParams.preset("bmw_320i", a_max=5.0)
    assert scenario_to_dict(wet)["vehicle"] == {"preset": "bmw_320i", "a_max": 5.0}
    assert library["lead-vehicle-emergency-braking"].vehicle == VehicleParams.preset("vw_vanagon")


# ------------------------------------------------------------------------------------------ round trip


def test_contracts_example_round_trips_exactly():
    scenario = scenario_from_dict(CONTRACTS_EXAMPLE)
    assert scenario_to_dict(scenario) == CONTRACTS_EXAMPLE
    assert scenario.obstacles[1].is_static and scenario.road.geometry.area == pytest.approx(1100.0)


def test_full_vehicle_fields_and_holes_round_trip(tmp_path):
    document = copy.deepcopy(CONTRACTS_EXAMPLE)
    document["vehicle"] = VehicleParams.preset("ford_escort").to_dict()
    document["road"]["drivable_area"].append(
        [[[200, -5], [300, -5], [300, 5], [200, 5]], [[240, -1], [250, -1], [250, 1], [240, 1]]]
    )
    document["obstacles"][0]["hold_last"] = True
    document["expected"] = {"status": "impact_minimized", "note": "test"}
    scenario = scenario_from_dict(document)
    assert scenario_to_dict(scenario) == document
    path = save_scenario(scenario, tmp_path / "s.json")
    assert json.loads(path.read_text()) == document


def test_floats_survive_the_file_round_trip(tmp_path):
    document = copy.deepcopy(CONTRACTS_EXAMPLE)
    awkward = [0.1 + 0.2, 1e-300, 12.3456789123456789, -2.0 / 3.0, math.pi]
    document["initial_state"].update(x=awkward[0], y=awkward[1], psi=awkward[4], v=awkward[2], yaw_rate=awkward[3])
    path = save_scenario(scenario_from_dict(document), tmp_path / "floats.json")
    state = load_scenario(path).initial_state
    assert [state.x, state.y, state.v, state.yaw_rate, state.psi] == awkward  # bit-exact, not approx


# ----------------------------------------------------------------------------------------- bad files


def mutate(change):
    document = copy.deepcopy(CONTRACTS_EXAMPLE)
    change(document)
    return document


BAD_DOCUMENTS = [
    (
        "missing-initial-speed",
        lambda d: d["initial_state"].pop("v"),
        MissingFieldError,
        r"^initial_state\.v is missing \(required field\)$",
    ),
    (
        "missing-radius",
        lambda d: d["obstacles"][2]["shape"].pop("radius"),
        MissingFieldError,
        r"^obstacles\[2\]\.shape\.radius is missing \(required field\)$",
    ),
    ("missing-name", lambda d: d.pop("name"), MissingFieldError, r"^name is missing \(required field\)$"),
    (
        "nan-position",
        lambda d: d["obstacles"][0]["states"][1].update(x=float("nan")),
        InvalidValueError,
        r"^obstacles\[0\]\.states\[1\]\.x must be finite, got nan$",
    ),
    (
        "infinite-speed",
        lambda d: d["initial_state"].update(v=float("inf")),
        InvalidValueError,
        r"^initial_state\.v must be finite, got inf$",
    ),
    (
        "negative-radius",
        lambda d: d["obstacles"][2]["shape"].update(radius=-1.0),
        InvalidValueError,
        r"^obstacles\[2\]\.shape\.radius must be in \(0, 10000\] m, got -1\.0$",
    ),
    (
        "zero-width",
        lambda d: d["obstacles"][0]["shape"].update(width=0),
        InvalidValueError,
        r"^obstacles\[0\]\.shape\.width must be in \(0, 10000\] m, got 0$",
    ),
    (
        "negative-speed",
        lambda d: d["initial_state"].update(v=-3.0),
        InvalidValueError,
        r"^initial_state\.v must be in \[0, 100\] m/s, got -3\.0$",
    ),
    (
        "unknown-shape",
        lambda d: d["obstacles"][0]["shape"].update(type="triangle"),
        UnknownShapeError,
        r"^obstacles\[0\]\.shape\.type must be one of 'rectangle', 'circle', 'polygon', got 'triangle'$",
    ),
    (
        "non-monotone-times",
        lambda d: d["obstacles"][0]["states"][1].update(t=0.0),
        TimeOrderError,
        r"^obstacles\[0\]\.states\[1\]\.t must be > 0\.0 s \(the previous state's t; times must be strictly "
        r"increasing\), got 0\.0$",
    ),
    (
        "unknown-preset",
        lambda d: d["vehicle"].update(preset="tesla"),
        UnknownPresetError,
        r"^vehicle\.preset must be one of 'ford_escort', 'bmw_320i', 'vw_vanagon', got 'tesla'$",
    ),
    (
        "incomplete-vehicle",
        lambda d: d.update(vehicle={"a_max": 9.0}),
        MissingFieldError,
        r"^vehicle\.r_turn is missing \(required field; give all VehicleParams fields or a preset\)$",
    ),
    (
        "typo-field",
        lambda d: d["obstacles"][1].update(hold=True),
        UnknownFieldError,
        r"^obstacles\[1\]\.hold: unknown field \(not part of the format\); valid fields: id, shape, states, "
        r"hold_last, type$",
    ),
    ("wrong-version", lambda d: d.update(format_version=2), FormatVersionError, r"^format_version must be 1, got 2$"),
    (
        "string-number",
        lambda d: d["initial_state"].update(x="0"),
        InvalidValueError,
        r"^initial_state\.x must be of type number \[m\], got '0'$",
    ),
    (
        "too-few-points",
        lambda d: d["obstacles"][1]["shape"].update(points=[[0, 0], [1, 0]]),
        InvalidValueError,
        r"^obstacles\[1\]\.shape\.points must have at least 3 points, got 2$",
    ),
    (
        "collinear-polygon",
        lambda d: d["obstacles"][1]["shape"].update(points=[[0, 0], [1, 0], [2, 0]]),
        InvalidGeometryError,
        r"^obstacles\[1\]\.shape\.points is degenerate: all points lie on one line \(zero area\)$",
    ),
    (
        "duplicate-id",
        lambda d: d["obstacles"][1].update(id="car-1"),
        DuplicateIdError,
        r"^obstacles\[1\]\.id 'car-1' is already used by obstacles\[0\]; ids must be unique$",
    ),
    (
        "rectangle-without-states",
        lambda d: d["obstacles"][0].pop("states"),
        MissingFieldError,
        r"^obstacles\[0\]\.states: a rectangle obstacle needs at least one state",
    ),
    (
        "wheelbase-below-the-vehicle-range",
        lambda d: d.update(vehicle={"preset": "bmw_320i", "wheelbase": 0.2}),
        InvalidValueError,
        r"^vehicle\.wheelbase must be in \[0\.3, 20\] m, got 0\.2$",
    ),
    (
        "turning-radius-above-the-vehicle-range",
        lambda d: d.update(
            vehicle={"a_max": 9.0, "r_turn": 1000.0, "wheelbase": 2.5, "steer_rate_max": 0.4, "length": 4, "width": 2}
        ),
        InvalidValueError,
        r"^vehicle\.r_turn must be in \[0\.5, 100\] m, got 1000\.0$",
    ),
    (
        "unknown-vehicle-field",
        lambda d: d["vehicle"].update(mass=1500),
        UnknownFieldError,
        r"^vehicle\.mass: unknown field \(not part of the format\); valid fields: preset, a_max, r_turn, ",
    ),
    (
        "shape-without-type",
        lambda d: d["obstacles"][0]["shape"].pop("type"),
        MissingFieldError,
        r"^obstacles\[0\]\.shape\.type is missing \(required field\)$",
    ),
    (
        "field-of-another-shape",
        lambda d: d["obstacles"][2]["shape"].update(length=3.0),
        UnknownFieldError,
        r"^obstacles\[2\]\.shape\.length: unknown field \(not part of the format\); valid fields: type, radius$",
    ),
    (
        "point-with-three-numbers",
        lambda d: d["obstacles"][1]["shape"].update(points=[[0, 0], [1, 0, 5], [1, 1]]),
        InvalidValueError,
        r"^obstacles\[1\]\.shape\.points\[1\] must be an \[x, y\] pair of numbers, got \[1, 0, 5\]$",
    ),
    (
        "coordinate-out-of-range",
        lambda d: d["obstacles"][1]["shape"].update(points=[[0, 0], [1e7, 0], [1, 1]]),
        InvalidValueError,
        r"^obstacles\[1\]\.shape\.points\[1\]\[0\] must be in \[-1e\+06, 1e\+06\] m, got 10000000\.0$",
    ),
    (
        "road-polygon-not-a-list",
        lambda d: d["road"].update(drivable_area=[5]),
        InvalidValueError,
        r"^road\.drivable_area\[0\] must be a polygon: a list of \[x, y\] points or a list of rings$",
    ),
    (
        "road-hole-too-short",
        lambda d: d["road"].update(drivable_area=[[[[0, 0], [9, 0], [9, 9]], [[1, 1], [2, 2]]]]),
        InvalidValueError,
        r"^road\.drivable_area\[0\]\[1\] must have at least 3 points, got 2$",
    ),
    (
        "bool-as-number",
        lambda d: d["initial_state"].update(x=True),
        InvalidValueError,
        r"^initial_state\.x must be of type number \[m\], got True$",
    ),
    (
        "null-for-an-optional-field",
        lambda d: d.update(description=None),
        InvalidValueError,
        r"^description must be of type string, got None$",
    ),
    (
        "bad-expected-status",
        lambda d: d.update(expected={"status": "fine"}),
        InvalidValueError,
        r"^expected\.status must be one of 'collision_free', 'impact_minimized', 'no_solution', got 'fine'$",
    ),
    (
        "self-intersecting-road",
        lambda d: d["road"].update(drivable_area=[[[0, 0], [1, 1], [1, 0], [0, 1]]]),
        InvalidGeometryError,
        r"^road\.drivable_area\[0\] is not a valid polygon: Self-intersection",
    ),
]


@pytest.mark.parametrize(
    ("change", "error", "message"), [b[1:] for b in BAD_DOCUMENTS], ids=[b[0] for b in BAD_DOCUMENTS]
)
def test_bad_file_gives_one_clear_error(tmp_path, change, error, message):
    path = tmp_path / "bad.json"
    # json.dumps writes NaN / Infinity literals, which Python's json (and so a careless producer) accepts.
    path.write_text(json.dumps(mutate(change)))
    with pytest.raises(error, match=message) as raised:
        load_scenario(path)
    assert isinstance(raised.value, FailsafeError) and isinstance(raised.value, ValueError)
    assert "\n" not in str(raised.value)


# Problems that need more than a JSON Schema (the dataclasses check them when the scenario is built).
BEYOND_THE_SCHEMA = {
    "nan-position",
    "infinite-speed",
    "non-monotone-times",
    "collinear-polygon",
    "duplicate-id",
    "rectangle-without-states",
    "self-intersecting-road",
}


def test_errors_carry_field_limit_and_value():
    document = mutate(lambda d: d["obstacles"][2]["shape"].update(radius=-1.0))
    with pytest.raises(InvalidValueError) as raised:
        scenario_from_dict(document)
    error = raised.value
    assert (error.field, error.limit, error.value) == ("obstacles[2].shape.radius", "(0, 10000]", -1.0)
    document = mutate(lambda d: d["obstacles"][0]["states"][1].update(t=0.0))
    with pytest.raises(TimeOrderError) as raised:
        scenario_from_dict(document)
    assert (raised.value.field, raised.value.limit, raised.value.value) == ("obstacles[0].states[1].t", "> 0.0", 0.0)


# ------------------------------------------------------------------------------------------------- schema


def test_committed_schema_is_the_generated_one():
    """scenarios/schema/scenario.schema.json is generated from scenarios/format.py: python -m scenarios.schema."""
    assert SCHEMA_PATH.read_text(encoding="utf-8") == schema_text()


def test_schema_limits_come_from_the_vehicle_ranges_and_presets():
    definitions = scenario_json_schema()["$defs"]
    for model in ("VehicleFieldsSpec", "PresetVehicleSpec"):
        properties = definitions[model]["properties"]
        for name, (lo, hi) in VEHICLE_RANGES.items():
            assert (properties[name]["minimum"], properties[name]["maximum"]) == (lo, hi), (model, name)
    assert definitions["PresetVehicleSpec"]["properties"]["preset"]["enum"] == list(PRESET_NAMES)


@pytest.mark.parametrize(
    "change",
    [b[1] for b in BAD_DOCUMENTS if b[0] not in BEYOND_THE_SCHEMA],
    ids=[b[0] for b in BAD_DOCUMENTS if b[0] not in BEYOND_THE_SCHEMA],
)
def test_independent_json_schema_check_rejects_what_the_format_rejects(schema_validator, change):
    """jsonschema (a test dependency only) reads the generated schema and agrees with the format's check."""
    document = mutate(change)
    assert not schema_validator.is_valid(document)


def test_contracts_example_is_valid_for_the_json_schema(schema_validator):
    schema_validator.validate(CONTRACTS_EXAMPLE)


def test_reading_scenarios_does_not_import_jsonschema():
    code = (
        "import sys, scenarios, planner, server, evaluation; "
        "scenarios.load_library(); "
        "assert 'jsonschema' not in sys.modules, 'jsonschema imported at runtime'"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_unreadable_files(tmp_path):
    (tmp_path / "broken.json").write_text('{"name": ')
    with pytest.raises(FileFormatError, match=r"broken\.json: not valid JSON: Expecting value at line 1 column 10$"):
        load_scenario(tmp_path / "broken.json")
    with pytest.raises(FileFormatError, match=r"unknown scenario file type '\.yaml'; expected \.json or \.xml$"):
        load_scenario(tmp_path / "s.yaml")
    with pytest.raises(FileFormatError, match=r"missing\.json: cannot read the file"):
        load_scenario(tmp_path / "missing.json")
    with pytest.raises(InvalidValueError, match=r"^a scenario must be a JSON object, got list$"):
        scenario_from_dict([])
