"""Property-based tests (hypothesis) where the input space is large.

- Extended-Model primitives from any admissible start: the friction circle, the turning radius and the steering
  rate hold along the whole trajectory; the states are continuous (also across the T / F / R stretches) and
  psi is the integral of the yaw rate; a primitive truncated at any time and continued from its end state with
  the same action is the same trajectory (the model has no hidden state).
- Scenario files: JSON -> model -> JSON gives the canonical document back, and the model survives the JSON text.
- The collision checker against the dense shapely reference of tests/test_collision_reference.py: it may report
  a contact the reference does not (within its false_alarm_bound), but never misses one.

The examples are derandomized (tests/conftest.py): the same on every run.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_collision_reference import CIRCLE_VERTICES, reference

from planner.collision import CollisionWorld, check_trajectories
from primitives import State, VehicleParams, extended_primitive
from scenarios import scenario_from_dict, scenario_to_dict
from scenarios.model import Circle, Obstacle, ObstacleState, Polygon, Rectangle

PRESETS = ("ford_escort", "bmw_320i", "vw_vanagon")
RELATIVE = 1e-6  # relative excess over a limit allowed for rounding
DENSE = 4001  # samples per primitive


def finite(lo: float, hi: float):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


# -------------------------------------------------------------------------------------------- primitives


@st.composite
def primitive_cases(draw):
    """(params, start, b, s): a preset (a_max possibly overridden), any admissible start, any action."""
    params = VehicleParams.preset(draw(st.sampled_from(PRESETS)))
    if draw(st.booleans()):
        params = dataclasses.replace(params, a_max=draw(finite(3.0, 12.0)))
    v = draw(finite(0.5, 40.0))
    b = draw(st.one_of(st.just(-1.0), finite(-1.0, -0.05)))
    s = draw(st.sampled_from((1, -1)))
    # the admissible yaw rates: |yaw_rate| v <= a_max sqrt(1 - b^2) and |yaw_rate| / v <= 1 / r_turn (b = -1:
    # straight starts only); the edges themselves are drawn too
    bound = min(params.a_max * math.sqrt(max(0.0, 1.0 - b * b)) / v, v / params.r_turn)
    fraction = draw(st.one_of(st.sampled_from((-1.0, 0.0, 1.0)), finite(-1.0, 1.0)))
    start = State(draw(finite(-100, 100)), draw(finite(-100, 100)), draw(finite(-4, 4)), v, fraction * bound)
    return params, start, b, s


def _dense(primitive):
    t = np.linspace(0.0, primitive.t_stop, DENSE)
    return t, primitive.states(t)


@given(primitive_cases())
@settings(max_examples=150)
def test_extended_primitives_keep_the_limits_along_the_trajectory(case):
    params, start, b, s = case
    primitive = extended_primitive(start, params, b, s)
    t, states = _dense(primitive)
    v, yaw_rate = states[:, 3], states[:, 4]
    assert primitive.t_stop == pytest.approx(-start.v / (b * params.a_max), rel=1e-12)
    np.testing.assert_allclose(v, start.v + b * params.a_max * t, rtol=0, atol=1e-9 * start.v)
    # friction circle: braking b a_max and the lateral v * yaw_rate together within a_max
    combined = np.hypot(b * params.a_max, v * yaw_rate)
    assert np.all(combined <= params.a_max * (1 + RELATIVE)), float(combined.max() / params.a_max - 1)
    # turning radius, and the steering rate of the kinematic angle delta = atan(L yaw_rate / v)
    moving = v > 1e-3 * start.v
    assert np.all(np.abs(yaw_rate[moving]) <= v[moving] / params.r_turn * (1 + RELATIVE) + 1e-12)
    delta = np.arctan(params.wheelbase * yaw_rate[moving] / v[moving])
    rate = np.abs(np.diff(delta)) / np.diff(t[moving])
    rounding = 1e-12 * (1.0 + np.abs(delta[1:])) / np.diff(t[moving])
    assert np.all(rate - rounding <= params.steer_rate_max * (1 + RELATIVE)), float(rate.max())
    # it stops, at rest and without turning
    stop = primitive.stop_state
    assert stop.v == 0.0 and stop.yaw_rate == 0.0
    np.testing.assert_allclose(states[-1], stop.as_array(), atol=1e-9)


@given(primitive_cases())
@settings(max_examples=100)
def test_extended_primitives_are_continuous_and_psi_integrates_the_yaw_rate(case):
    params, start, b, s = case
    primitive = extended_primitive(start, params, b, s)
    t, states = _dense(primitive)
    dt = t[1] - t[0]
    step = np.abs(np.diff(states, axis=0))
    assert np.all(np.hypot(step[:, 0], step[:, 1]) <= start.v * dt * (1 + 1e-9) + 1e-12)
    assert np.all(step[:, 3] <= abs(b) * params.a_max * dt * (1 + 1e-9) + 1e-12)
    # the yaw rate changes at most as fast as braking along the tightest curve and steering at the rate limit
    curvature_max = 1.0 / params.r_turn
    yaw_acceleration = (
        abs(b) * params.a_max * curvature_max
        + start.v * params.steer_rate_max * (1.0 + (params.wheelbase * curvature_max) ** 2) / params.wheelbase
    )
    assert np.all(step[:, 4] <= yaw_acceleration * dt * (1 + 1e-6) + 1e-12)
    # psi is the integral of the yaw rate (trapezoid error: second order in dt)
    trapezoid = 0.5 * (states[1:, 4] + states[:-1, 4]) * dt
    assert np.all(np.abs(np.diff(states[:, 2]) - trapezoid) <= yaw_acceleration * dt**2 + 1e-12)
    # no jump where one stretch hands over to the next
    for _, _, t_edge in primitive.segments[:-1]:
        before, after = primitive.states([max(0.0, t_edge - 1e-9), t_edge + 1e-9])
        np.testing.assert_allclose(before, after, atol=1e-6)


@given(primitive_cases(), finite(0.01, 0.99))
@settings(max_examples=100)
def test_a_truncated_primitive_continued_from_its_end_state_is_the_same_trajectory(case, fraction):
    params, start, b, s = case
    primitive = extended_primitive(start, params, b, s)
    t_cut = fraction * primitive.t_stop
    first = primitive.truncated(t_cut)
    assert first.t_end == t_cut and first.end_state == primitive.state_at(t_cut)
    rest = extended_primitive(first.end_state, params, b, s)
    assert rest.t_stop == pytest.approx(primitive.t_stop - t_cut, rel=1e-9, abs=1e-12)
    t = np.linspace(t_cut, primitive.t_stop, 500)
    scale = 1.0 + abs(start.x) + abs(start.y) + start.v * primitive.t_stop
    np.testing.assert_allclose(rest.states(t - t_cut), primitive.states(t), rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(rest.stop_state.as_array(), primitive.stop_state.as_array(), atol=1e-9 * scale)


# --------------------------------------------------------------------------------------------- scenarios

coordinate = finite(-500.0, 500.0)
heading = finite(-math.pi, math.pi)


@st.composite
def star_polygons(draw, max_radius: float = 5.0):
    """A simple polygon (star-shaped around its centre, counter-clockwise), as a list of [x, y]."""
    n = draw(st.integers(3, 9))
    cx, cy = draw(coordinate), draw(coordinate)
    jitter = draw(st.lists(finite(-0.3, 0.3), min_size=n, max_size=n))
    radii = draw(st.lists(finite(0.3, max_radius), min_size=n, max_size=n))
    angles = [(i + jitter[i]) * 2.0 * math.pi / n for i in range(n)]
    return [[cx + r * math.cos(a), cy + r * math.sin(a)] for r, a in zip(radii, angles, strict=True)]


@st.composite
def obstacle_states(draw):
    count = draw(st.integers(1, 6))
    steps = draw(st.lists(finite(0.05, 2.0), min_size=count, max_size=count))
    t0 = draw(finite(-1.0, 1.0))
    times = np.cumsum([t0, *steps[1:]]).tolist()
    return [{"t": t, "x": draw(coordinate), "y": draw(coordinate), "psi": draw(heading)} for t in times]


@st.composite
def obstacles(draw, index: int):
    kind = draw(st.sampled_from(("rectangle", "circle", "polygon", "world-polygon")))
    item = {"id": f"obstacle-{index}"}
    if kind == "rectangle":
        item["shape"] = {"type": "rectangle", "length": draw(finite(0.1, 20.0)), "width": draw(finite(0.1, 5.0))}
    elif kind == "circle":
        item["shape"] = {"type": "circle", "radius": draw(finite(0.05, 5.0))}
    else:
        item["shape"] = {"type": "polygon", "points": draw(star_polygons())}
    if kind != "world-polygon":
        item["states"] = draw(obstacle_states())
        if draw(st.booleans()):
            item["hold_last"] = True
    return item


@st.composite
def scenario_documents(draw):
    """Scenario files in the canonical form scenario_to_dict writes (defaults left out)."""
    preset = draw(st.sampled_from(PRESETS))
    vehicle = {"preset": preset}
    if draw(st.booleans()):
        vehicle["a_max"] = draw(finite(3.0, 12.0).filter(lambda a: a != VehicleParams.preset(preset).a_max))
    document = {"format_version": 1, "name": draw(st.from_regex(r"[a-z][a-z0-9-]{0,20}", fullmatch=True))}
    if draw(st.booleans()):
        document["description"] = draw(st.text(min_size=1, max_size=40))
    document["vehicle"] = vehicle
    v = draw(finite(0.0, 40.0))
    document["initial_state"] = {
        "x": draw(coordinate),
        "y": draw(coordinate),
        "psi": draw(heading),
        "v": v,
        "yaw_rate": draw(finite(-0.2, 0.2)) if v > 0 else 0.0,
    }
    count = draw(st.integers(0, 4))
    if count:
        document["obstacles"] = [draw(obstacles(i)) for i in range(count)]
    if draw(st.booleans()):
        document["road"] = {
            "drivable_area": [draw(star_polygons(max_radius=200.0)) for _ in range(draw(st.integers(1, 3)))]
        }
    return document


@given(scenario_documents())
@settings(max_examples=150)
def test_scenario_json_model_json_round_trip(document):
    scenario = scenario_from_dict(document)
    written = scenario_to_dict(scenario)
    assert written == document
    again = scenario_from_dict(json.loads(json.dumps(written)))  # through the JSON text, floats and all
    assert again == scenario and scenario_to_dict(again) == written


# ----------------------------------------------------------------------------------------------- collision


@st.composite
def collision_cases(draw):
    """One ego trajectory (3 samples, arc or chord between them) and one obstacle near it, often touching."""
    size = (draw(finite(3.0, 5.0)), draw(finite(1.5, 2.2)))
    dt = draw(finite(0.05, 0.3))
    poses = np.zeros((1, 3, 3))
    poses[0, 0] = [draw(finite(-5, 5)), draw(finite(-5, 5)), draw(heading)]
    for i in (1, 2):
        turn = draw(st.one_of(st.just(0.0), finite(-1.5, 1.5)))
        chord = draw(st.one_of(st.just(0.0), finite(0.0, 3.0)))
        direction = poses[0, i - 1, 2] + turn / 2 + draw(finite(-0.5, 0.5))
        poses[0, i] = poses[0, i - 1] + [chord * math.cos(direction), chord * math.sin(direction), turn]
    kind = draw(st.sampled_from(("rectangle", "circle", "polygon")))
    if kind == "rectangle":
        shape = Rectangle(draw(finite(0.5, 6.0)), draw(finite(0.3, 3.0)))
    elif kind == "circle":
        shape = Circle(draw(finite(0.2, 2.0)))
    else:
        points = draw(star_polygons(max_radius=3.0))
        centre = np.mean(points, axis=0)
        shape = Polygon(tuple((x - centre[0], y - centre[1]) for x, y in points))
    centre = poses[0, 1, :2] + [draw(finite(-6, 6)), draw(finite(-6, 6))]
    psi = draw(heading)
    if draw(st.booleans()):  # static
        states = (ObstacleState(0.0, float(centre[0]), float(centre[1]), psi),)
    else:  # moving through the window, with a kink inside it
        velocity = np.array([draw(finite(-12, 12)), draw(finite(-12, 12))])
        kink = draw(finite(0.0, 2 * dt))
        times = [-0.3, kink, 2 * dt + 0.3]
        wobble = draw(finite(-0.5, 0.5))
        states = tuple(
            ObstacleState(t, *(centre + (t - dt) * velocity + (wobble if t == kink else 0.0)), psi + 0.5 * t)
            for t in times
        )
    return np.array([0.0, dt, 2 * dt]), poses, draw(st.booleans()), Obstacle("o", shape, states), size


@given(collision_cases())
@settings(max_examples=200)
def test_the_collision_check_never_misses_a_contact_of_the_dense_reference(case):
    t, poses, arc, obstacle, size = case
    distance, slack, _ = reference(t, poses, np.array([arc]), [obstacle], size)
    report = check_trajectories(CollisionWorld([obstacle], vehicle_size=size), t, poses)
    touching = distance[0] <= 0.0  # (T - 1, sub-steps + 1)
    if touching.any():
        assert report.collides[0], f"missed: reference distance {distance.min():.3g} m"
        first = int(np.argmax(touching.any(axis=1)))
        assert np.searchsorted(t, report.first_collision_time[0]) <= first, "reported too late"
    if report.collides[0]:
        interval = int(np.searchsorted(t, report.first_collision_time[0]))
        # the reference's discs are inscribed polygons: a little inside the true circle
        circle = isinstance(obstacle.shape, Circle)
        radius_error = obstacle.shape.radius * (1 - math.cos(math.pi / CIRCLE_VERTICES)) if circle else 0.0
        allowed = report.false_alarm_bound[0] + slack[0, interval] + radius_error + 1e-9
        assert distance[0, interval].min() <= allowed, "a false alarm beyond the documented bound"
    assert report.min_clearance[0] <= min(distance.min(), report.clearance_horizon) + 1e-9
