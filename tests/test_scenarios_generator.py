"""Seeded scenario generator and the ``failsafe generate`` command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import shapely
from typer.testing import CliRunner

from failsafe_cli.main import app
from scenarios import generate_scenarios, load_scenario, scenario_from_dict, scenario_to_dict
from scenarios.errors import InvalidValueError
from scenarios.generator import EGO_CLEARANCE


def ego_footprint(scenario):
    state, vehicle = scenario.initial_state, scenario.vehicle
    corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * (vehicle.length / 2, vehicle.width / 2)
    rotation = np.array([[math.cos(state.psi), -math.sin(state.psi)], [math.sin(state.psi), math.cos(state.psi)]])
    return shapely.Polygon(corners @ rotation.T + (state.x, state.y))


@pytest.fixture(scope="module")
def generated():
    return generate_scenarios(11, 40, density=10.0, speed_range=(3.0, 35.0), moving_fraction=0.5)


def test_same_seed_same_scenarios_and_prefix_stability(generated):
    again = generate_scenarios(11, 40, density=10.0, speed_range=(3.0, 35.0), moving_fraction=0.5)
    assert [scenario_to_dict(s) for s in again] == [scenario_to_dict(s) for s in generated]
    prefix = generate_scenarios(11, 5, density=10.0, speed_range=(3.0, 35.0), moving_fraction=0.5)
    assert prefix == generated[:5]
    other = generate_scenarios(12, 5, density=10.0, speed_range=(3.0, 35.0), moving_fraction=0.5)
    assert other != prefix


def test_generated_scenarios_round_trip_exactly(generated):
    for scenario in generated:
        document = scenario_to_dict(scenario)
        assert scenario_from_dict(document) == scenario
        assert scenario_to_dict(scenario_from_dict(json.loads(json.dumps(document)))) == document


def test_no_obstacle_near_the_ego_at_the_start(generated):
    for scenario in generated:
        ego = ego_footprint(scenario)
        assert scenario.road.geometry.contains(ego), scenario.name
        for obstacle in scenario.obstacles:
            polygon = obstacle.world_polygon_at(0.0)
            assert polygon is not None
            assert polygon.distance(ego) >= EGO_CLEARANCE - 1e-6, (scenario.name, obstacle.id)


def test_options_control_speed_density_and_motion(generated):
    speeds = [s.initial_state.v for s in generated]
    assert 3.0 <= min(speeds) and max(speeds) <= 35.0
    assert any(s.initial_state.yaw_rate != 0 for s in generated), "some roads are curves"
    for scenario in generated:
        state = scenario.initial_state
        assert abs(state.yaw_rate) * state.v <= 2.5 + 1e-9
        assert abs(state.yaw_rate) / state.v <= 0.1 + 1e-12
    counts = [len(s.obstacles) for s in generated]
    assert np.mean(counts) > 4
    still = generate_scenarios(11, 10, density=10.0, moving_fraction=0.0)
    assert all(o.is_static for s in still for o in s.obstacles)
    moving = generate_scenarios(11, 10, density=10.0, moving_fraction=1.0)
    assert all(not o.is_static for s in moving for o in s.obstacles)
    empty = generate_scenarios(11, 10, density=0.0)
    assert all(not s.obstacles for s in empty)
    slow = generate_scenarios(3, 10, speed_range=(1.0, 2.0))
    assert all(1.0 <= s.initial_state.v <= 2.0 for s in slow)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"count": 0}, r"^count must be an integer >= 1, got 0$"),
        ({"density": -1.0}, r"^density must be >= 0 obstacles per 100 m, got -1\.0$"),
        ({"speed_range": (10.0, 5.0)}, r"^speed range must satisfy 0 < speed_min <= speed_max <= 70 m/s"),
        ({"moving_fraction": 1.5}, r"^moving_fraction must be in \[0, 1\], got 1\.5$"),
    ],
)
def test_bad_generator_options(kwargs, message):
    arguments = {"count": 1, **kwargs}
    count = arguments.pop("count")
    with pytest.raises(InvalidValueError, match=message):
        generate_scenarios(0, count, **arguments)


def test_cli_writes_numbered_files(tmp_path):
    out = tmp_path / "set"
    result = CliRunner().invoke(
        app,
        [
            "generate",
            "--seed",
            "5",
            "--count",
            "3",
            "--out",
            str(out),
            "--density",
            "6",
            "--speed-min",
            "8",
            "--speed-max",
            "12",
            "--moving-fraction",
            "0.25",
        ],
    )
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == ["gen-00000.json", "gen-00001.json", "gen-00002.json"]
    expected = generate_scenarios(5, 3, density=6.0, speed_range=(8.0, 12.0), moving_fraction=0.25)
    loaded = [load_scenario(out / f"gen-{i:05d}.json") for i in range(3)]
    assert loaded == expected
    assert "wrote 3 scenario(s)" in result.output


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--count", "0"], "error: --count must be an integer >= 1, got 0"),
        (["--moving-fraction", "2"], "error: --moving-fraction must be in [0, 1], got 2.0"),
        (["--speed-min", "10", "--speed-max", "5"], "error: --speed-min/--speed-max must satisfy"),
        (["--density", "-1"], "error: --density must be >= 0 obstacles per 100 m, got -1.0"),
    ],
)
def test_cli_bad_option_exits_non_zero_with_one_line(tmp_path, arguments, message):
    result = CliRunner().invoke(app, ["generate", "--out", str(tmp_path / "x"), *arguments])
    assert result.exit_code == 2
    assert result.output.count("\n") == 1 and result.output.startswith(message)
    assert not (tmp_path / "x").exists()


def test_cli_out_must_be_a_directory(tmp_path):
    target = tmp_path / "file.json"
    target.write_text("{}")
    result = CliRunner().invoke(app, ["generate", "--count", "1", "--out", str(target)])
    assert result.exit_code == 2 and result.output.strip() == f"error: --out {target} exists and is not a directory"
