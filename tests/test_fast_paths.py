"""The planner's fast paths give what the checked public functions give, bit for bit, and still reject bad input;
the cost they compute is the documented formula (checked on plans whose terms are known by hand).

``primitives.ExtendedActions`` (is_admissible / extended_states for a fixed action list), ``planner.collision.
check_planned`` (check_trajectories without input checks) and the vectorized children and impacts of
``TreePlanner.expand_batch`` (against the per-candidate loops they replaced).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import PlanStatus, plan
from planner.collision import CollisionWorld, check_planned, check_trajectories
from planner.options import PlanOptions
from planner.tree import COST_TIE, MIN_CHILD_SPEED, Node, TreePlanner, impact_key
from primitives import (
    ExtendedActions,
    InadmissibleStartError,
    InvalidParameterError,
    InvalidStateError,
    VehicleParams,
    extended_primitive,
    extended_states,
    is_admissible,
)
from scenarios import generate_scenarios, load_library, scenario_from_dict

PARAMS = VehicleParams.preset("bmw_320i")
B = np.array([-1.0, -0.95, -0.95, -0.8, -0.8, -0.6, -0.6])
S = np.array([1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0])


def random_starts(seed: int, n: int) -> np.ndarray:
    """(n, 5) starts over the whole admissible range and beyond, with some exactly on a limit or straight."""
    rng = np.random.default_rng(seed)
    v = rng.uniform(0.5, 40.0, n)
    lateral = rng.uniform(-1.2, 1.2, n) * PARAMS.a_max  # up to beyond the friction circle
    yaw_rate = lateral / v
    yaw_rate[::7] = 0.0  # straight starts: the only ones admissible for b = -1
    on_friction = np.arange(n) % 11 == 3
    yaw_rate[on_friction] = PARAMS.friction_yaw_limit(-0.8) / v[on_friction]
    on_radius = np.arange(n) % 13 == 5
    yaw_rate[on_radius] = v[on_radius] / PARAMS.r_turn
    return np.column_stack([rng.uniform(-50, 50, n), rng.uniform(-50, 50, n), rng.uniform(-4, 4, n), v, yaw_rate])


def test_admissible_is_is_admissible():
    actions = ExtendedActions(PARAMS, B, S)
    starts = random_starts(1, 400)
    got = actions.admissible(starts)
    assert got.shape == (len(starts), B.size) and got.dtype == bool
    expected = is_admissible(
        np.repeat(starts, B.size, axis=0), PARAMS, np.tile(B, len(starts)), np.tile(S, len(starts))
    ).reshape(len(starts), B.size)
    np.testing.assert_array_equal(got, expected)
    assert 0 < got.sum() < got.size  # both answers occur


@pytest.mark.parametrize("chords", [None, 1, 3])
def test_states_are_extended_states_bit_for_bit(chords):
    rule = "exact" if chords is None else "chord"
    actions = ExtendedActions(PARAMS, B, S, chords=chords, t_rule=rule)
    starts = random_starts(2, 120)
    owner, action = np.nonzero(actions.admissible(starts))
    t = np.arange(61) * 0.05
    got = actions.states(starts[owner], action, t)
    expected = extended_states(starts[owner], PARAMS, B[action], S[action], t, chords=chords, t_rule=rule)
    assert got.shape == expected.shape == (owner.size, t.size, 5)
    assert got.tobytes() == expected.tobytes()


@pytest.mark.parametrize(
    ("column", "value", "field"), [(0, math.nan, "state.x"), (4, math.inf, "state.yaw_rate"), (3, 0.0, "state.v")]
)
def test_bad_starts_are_named(column, value, field):
    actions = ExtendedActions(PARAMS, B, S)
    starts = random_starts(3, 5)
    starts[2, column] = value
    with pytest.raises(InvalidStateError, match=field):
        actions.admissible(starts)
    with pytest.raises(InvalidStateError, match=field):
        actions.states(starts, np.zeros(5, dtype=int), np.array([0.0, 0.1]))


def test_inadmissible_starts_are_rejected_as_by_extended_states():
    actions = ExtendedActions(PARAMS, B, S)
    starts = random_starts(5, 40)
    ok = actions.admissible(starts)
    k, a = np.argwhere(~ok)[0]
    with pytest.raises(InadmissibleStartError, match="inadmissible") as caught:
        actions.states(starts[[k]], np.array([a]), np.array([0.0, 0.1]))
    with pytest.raises(InadmissibleStartError) as expected:
        extended_states(starts[[k]], PARAMS, B[[a]], S[[a]], np.array([0.0, 0.1]))
    assert str(caught.value) == str(expected.value)


def test_bad_shapes_and_actions_are_rejected():
    actions = ExtendedActions(PARAMS, B, S)
    with pytest.raises(InvalidStateError, match="shape"):
        actions.admissible(np.zeros((3, 4)))
    with pytest.raises(InvalidParameterError, match="t must be"):
        actions.states(random_starts(4, 2), np.zeros(2, dtype=int), np.array([0.0, math.nan]))
    with pytest.raises(InvalidParameterError, match=r"b must be in \[-1, 0\)"):
        ExtendedActions(PARAMS, [-0.5, 0.0], [1, 1])
    with pytest.raises(InvalidParameterError, match="s must be"):
        ExtendedActions(PARAMS, [-0.5], [2])
    with pytest.raises(InvalidParameterError, match="chords"):
        ExtendedActions(PARAMS, B, S, chords=0, t_rule="chord")
    with pytest.raises(InvalidParameterError, match="params"):
        ExtendedActions({"a_max": 10.0}, B, S)
    assert ExtendedActions(PARAMS, B, S).admissible(np.zeros((0, 5))).shape == (0, B.size)


def test_check_planned_is_check_trajectories():
    scenario = generate_scenarios(seed=7, count=3, density=6.0)[2]
    world = CollisionWorld.from_scenario(scenario)
    dt = 0.1
    world.prepare(dt, 6.0)
    start = scenario.initial_state
    actions = ExtendedActions(scenario.vehicle, B, S)
    row = start.as_array()[None]
    action = np.flatnonzero(actions.admissible(row)[0])
    size = (scenario.vehicle.length, scenario.vehicle.width)
    for steps0, n in [(0, 40), (3, 25), (11, 2)]:
        t = np.arange(n) * dt
        poses = actions.states(np.repeat(row, action.size, axis=0), action, t)[:, :, :3]
        poses = poses + np.linspace(0.0, 3.0, action.size)[:, None, None]  # some clear, some hitting
        got = check_planned(world, t, poses, size, 1.0, t_offset=steps0 * dt)
        expected = check_trajectories(world, t, poses, vehicle_size=size, clearance_horizon=1.0, t_offset=steps0 * dt)
        for name in (
            "collides",
            "first_collision_time",
            "min_clearance",
            "off_road",
            "first_off_road_time",
            "margin",
            "false_alarm_bound",
        ):
            assert getattr(got, name).tobytes() == getattr(expected, name).tobytes(), name
        assert got.obstacle_ids == expected.obstacle_ids


OPEN_PLANE = {
    "format_version": 1,
    "name": "open-plane",
    "vehicle": {"preset": "bmw_320i"},
    "initial_state": {"x": 0.0, "y": 0.0, "psi": 0.0, "v": 16.0, "yaw_rate": 0.0},
}
ONE_COMPLETION = {"max_depth": 0, "budget_ms": 60_000.0, "validate": False}  # the start's completions alone


@pytest.mark.parametrize("gap", [0.3, 0.5, 0.8, 1.5])
def test_cost_of_straight_braking_beside_a_wall_is_the_documented_formula(gap):
    """cost = w_time t_stop + w_clearance max(0, clearance_target - min_clearance) + w_steering int |yaw_rate| dt
    (planner.tree): full straight braking along a wall ``gap`` [m] beside the ego's side, by hand:
    t_stop = v0 / a_max, min_clearance = gap, no steering."""
    params = PARAMS
    edge = params.width / 2 + gap
    wall = {
        "id": "wall",
        "shape": {"type": "polygon", "points": [[-50, edge], [100, edge], [100, edge + 1], [-50, edge + 1]]},
    }
    scenario = scenario_from_dict({**OPEN_PLANE, "obstacles": [wall]})
    weights = {"time": 1.5, "clearance": 2.0, "clearance_target": 1.0, "steering": 0.3}
    result = plan(scenario, b_values=(-1.0,), steering=(1,), weights=weights, **ONE_COMPLETION)
    t_stop = 16.0 / params.a_max
    assert result.status is PlanStatus.COLLISION_FREE
    assert result.trajectory[-1, 0] == pytest.approx(t_stop, abs=1e-12)
    assert result.min_clearance == pytest.approx(min(gap, 1.0), abs=1e-9)  # reported up to the target only
    assert result.cost == pytest.approx(1.5 * t_stop + 2.0 * max(0.0, 1.0 - gap), abs=1e-9)


def test_cost_of_a_steered_stop_is_the_documented_formula():
    """One Extended-Model completion (b = -0.8, s = +1) on an open plane: t_stop = v0 / (0.8 a_max), no
    clearance term, and the steering effort int |yaw_rate| dt integrated independently (fine trapezoid on the
    closed form; the planner integrates on its dt grid)."""
    scenario = scenario_from_dict(OPEN_PLANE)
    weights = {"time": 1.0, "clearance": 0.5, "clearance_target": 1.0, "steering": 2.0}
    result = plan(scenario, b_values=(-0.8,), steering=(1,), weights=weights, **ONE_COMPLETION)
    primitive = extended_primitive(scenario.initial_state, PARAMS, b=-0.8, s=1)
    t = np.linspace(0.0, primitive.t_stop, 200_001)
    yaw_rate = np.abs(primitive.states(t)[:, 4])
    effort = float(np.sum(0.5 * (yaw_rate[1:] + yaw_rate[:-1]) * np.diff(t)))
    assert primitive.t_stop == pytest.approx(16.0 / (0.8 * PARAMS.a_max), rel=1e-12)
    assert effort > 0.5  # a real steering term: a formula without it would be off by far more than the tolerance
    assert result.status is PlanStatus.COLLISION_FREE and result.min_clearance == pytest.approx(1.0)
    assert result.cost == pytest.approx(primitive.t_stop + 2.0 * effort, abs=2e-3)


def _loop_children_and_impact(planner: TreePlanner, node, best_cost: float):
    """The children (b, s, duration, steps, effort, bound) and the best impact by the per-candidate loops that
    expand_batch had before it was vectorized, from the public functions.  (Its cost and bound follow the same
    formula as the planner: the formula itself is checked on hand-computed plans by the tests above.)"""
    opts, params, dt = planner.options, planner.params, planner.options.dt
    state = node.state
    ok = is_admissible(
        np.repeat(state[None], planner.action_b.size, axis=0), params, planner.action_b, planner.action_s
    )
    b, s = planner.action_b[ok], planner.action_s[ok]
    starts = np.repeat(state[None], b.size, axis=0)
    t_stop = -starts[:, 3] / (b * params.a_max)
    n = int(math.ceil(t_stop.max() / dt - 1e-9)) + 1
    completion = extended_states(
        starts, params, b, s, np.arange(n) * dt, chords=opts.actions.chords, t_rule=opts.actions.t_rule
    )
    t0 = node.steps * dt
    report = check_trajectories(
        planner.world,
        np.arange(n) * dt,
        completion[:, :, :3],
        vehicle_size=planner.vehicle_size,
        clearance_horizon=opts.weights.clearance_target,
        t_offset=t0,
    )
    collision_time = np.where(report.collides, report.first_collision_time, np.inf)
    off_road_time = np.where(report.off_road, report.first_off_road_time, np.inf)
    contact_time = np.minimum(collision_time, off_road_time)
    if not opts.count_after_stop:
        contact_time = np.where(contact_time >= t0 + t_stop, np.inf, contact_time)
    yaw = np.abs(completion[:, :, 4])
    w = opts.weights
    effort = node.effort + dt * (yaw.sum(axis=1) - 0.5 * (yaw[:, 0] + yaw[:, -1]))
    cost = (
        w.time * (t0 + t_stop)
        + w.clearance * np.maximum(0.0, w.clearance_target - report.min_clearance)
        + w.steering * effort
    )
    impacts = []
    for k in range(b.size):
        if not math.isinf(contact_time[k]):
            index = min(max(int(round((contact_time[k] - t0) / dt)), 0), n - 1)
            impacts.append((float(completion[k, index, 3]), -float(contact_time[k]), float(cost[k])))
    children = []
    for k in range(b.size):
        if len(node.actions) >= opts.max_depth:
            continue
        for steps in planner._duration_steps:
            duration = steps * dt
            if duration >= t_stop[k] - dt or contact_time[k] < t0 + duration:
                continue
            child_state = completion[k, steps]
            if child_state[3] < MIN_CHILD_SPEED:
                continue
            yaw_edge = yaw[k, : steps + 1]
            child_effort = node.effort + dt * (yaw_edge.sum() - 0.5 * (yaw_edge[0] + yaw_edge[-1]))
            bound = w.time * (t0 + duration + child_state[3] / params.a_max) + w.steering * child_effort
            if bound < best_cost - COST_TIE:
                children.append((float(b[k]), int(s[k]), duration, steps, float(child_effort), float(bound)))
    return children, min(impacts, default=None)


@pytest.mark.parametrize("name", ["highway-debris-swerve", "stopped-car-ahead-swerve-left", "boxed-in-no-escape"])
def test_expansion_matches_the_per_candidate_loops(name):
    scenario = load_library()[name]
    planner = TreePlanner(scenario, PlanOptions(validate=False))
    frontier = [Node(0, scenario.initial_state.as_array()[None, :], (), 0.0, 0.0)]
    checked = 0
    while frontier and checked < 12:
        node = frontier.pop(0)
        for best_cost in (math.inf, 3.0):
            _, impacts, children = planner.expand(node, best_cost)
            expected_children, expected_impact = _loop_children_and_impact(planner, node, best_cost)
            got = [
                (*child.actions[-1], child.steps - node.steps, float(child.effort), float(child.lower_bound))
                for child, _ in children
            ]
            assert got == expected_children
            for child, edge in children:
                assert edge.shape == (child.steps - node.steps + 1, 2)
                np.testing.assert_array_equal(child.path[: node.path.shape[0]], node.path)
            assert len(impacts) == (expected_impact is not None)
            if impacts:
                assert impact_key(impacts[0]) == expected_impact
        frontier.extend(child for child, _ in children)
        checked += 1


def test_the_search_uses_only_the_compiled_versions_the_setup_loads():
    # numba compiles one version per argument type (read-only arrays are a type of their own): a fast path that
    # passed other types would compile or load one inside the first budget.  In a fresh process: the versions
    # of the model's and the collision checker's kernels after the setup (TreePlanner) are all the search uses.
    # (The first scenario has one obstacle, the others more: their obstacle tables have other memory layouts.)
    code = """
import json
from planner import _collision_kernels
from planner.options import PlanOptions
from planner.tree import TreePlanner
from primitives import extended, pieces
from scenarios import generate_scenarios, load_library
kernels = (pieces._states_kernel, pieces._start_poses_kernel, extended._table_kernel, _collision_kernels.check_batch)
library = load_library()
scenarios = ([library["boxed-in-no-escape"]] + [s for name, s in library.items() if name != "boxed-in-no-escape"][:7]
             + generate_scenarios(seed=2026, count=12))
assert len(scenarios[0].obstacles) == 1 and all(len(s.obstacles) > 1 for s in scenarios[-12:][:3])
planners = [TreePlanner(scenario, PlanOptions(validate=False, budget_ms=10_000)) for scenario in scenarios]
before = [len(k.signatures) for k in kernels]
for planner in planners:
    planner.solve(__import__("planner").result.Budget(10_000))
print(json.dumps([before, [len(k.signatures) for k in kernels]]))
"""
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300)
    before, after = json.loads(out.stdout.strip().splitlines()[-1])
    assert after == before
