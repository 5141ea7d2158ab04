"""ST-model validation: the simulator against vehiclemodels' own numbers and scipy, tracking of every
primitive type, infeasible plans, a plan that is clear but whose ST path is not, and the planner's use of it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from planner import PlanStatus, check_trajectories, plan
from planner.validation import (
    TrajectoryInputError,
    commonroad_vehicle,
    simulate_st,
    simulate_tracking,
    st_dynamics,
    st_parameters_for,
    validate_trajectory,
)
from primitives import InadmissibleStartError, State, VehicleParams, extended_primitive
from scenarios import Circle, Obstacle, ObstacleState, Scenario, load_library

BMW = VehicleParams.preset("bmw_320i")
G = 9.81


def _open_scenario(start: State, vehicle: VehicleParams = BMW, obstacles=()) -> Scenario:
    return Scenario(
        name="open",
        vehicle=vehicle,
        initial_state=start,
        obstacles=tuple(obstacles),
        vehicle_preset="bmw_320i" if vehicle == BMW else None,
    )


def _trajectory(primitive, dt: float = 0.05) -> np.ndarray:
    t = np.append(np.arange(0.0, primitive.t_stop, dt), primitive.t_stop)
    return np.column_stack([t, primitive.states(t)])


# --- the simulator itself ---------------------------------------------------------------------------------------


def test_st_reproduces_vehiclemodels_example_numbers():
    """vehiclemodels' unit test (test_zeroInitialVelocity): from rest, 1 s of constant inputs, odeint."""
    p = commonroad_vehicle("bmw_320i")
    accelerate = simulate_st([0, 0, 0, 0, 0, 0, 0], [0.15, 0.63 * G], 1.0, p)
    expected = [
        3.0731976046859715,
        0.2869835398304389,
        0.15,
        6.1802999999999999,
        0.1097747074946325,
        0.3248268063223301,
        0.0697547542798040,
    ]
    assert np.allclose(accelerate, expected, atol=5e-5)
    decelerate = simulate_st([0, 0, 0, 0, 0, 0, 0], [0.0, -0.7 * G], 1.0, p)  # the bare model drives backwards
    assert np.allclose(decelerate, [-3.4335, 0, 0, -6.867, 0, 0, 0], atol=1e-9)


def test_st_integration_matches_scipy_at_speed():
    """Our sub-stepped RK4 against LSODA with tight tolerances on a braking-while-steering manoeuvre."""
    p = commonroad_vehicle("bmw_320i")
    x0 = [0.0, 0.0, 0.02, 15.0, 0.1, 0.12, 0.0]
    u = [0.1, -5.0]
    reference = solve_ivp(lambda t, x: st_dynamics(x, u, p), (0.0, 1.5), x0, method="LSODA", rtol=1e-11, atol=1e-11).y[
        :, -1
    ]
    ours = simulate_st(x0, u, 1.5, p, step=0.01)
    assert np.allclose(ours, reference, atol=2e-6)


def _st_inputs_across_the_space(rng, count: int):
    """States and inputs over the whole ST input space: both branches (|v| < 0.1 m/s kinematic), reversing,
    steering angles and rates beyond the limits, accelerations beyond a_max and at the speed limits."""
    x = np.column_stack(
        [
            rng.uniform(-50, 50, count),
            rng.uniform(-50, 50, count),
            rng.uniform(-1.2, 1.2, count),
            rng.choice([rng.uniform(-14, 52, count), rng.uniform(-0.1, 0.1, count)], axis=0),
            rng.uniform(-4, 4, count),
            rng.uniform(-2, 2, count),
            rng.uniform(-0.5, 0.5, count),
        ]
    )
    x[:8, 3] = [0.0, 0.1, -0.1, 0.0999, 7.319, 50.8, -13.9, 60.0]  # the branch switch, v_switch, the limits
    x[:4, 2] = [1.066, -1.066, 1.2, -1.2]
    u = np.column_stack([rng.uniform(-0.6, 0.6, count), rng.uniform(-15, 15, count)])
    u[:6] = [[0.4, 0.0], [-0.4, -11.5], [0.0, 11.5], [0.5, -20.0], [-0.5, 20.0], [0.0, 0.0]]
    return x, u


@pytest.mark.parametrize("vehicle", ["ford_escort", "bmw_320i", "vw_vanagon"])
def test_compiled_st_model_is_vehiclemodels_own(vehicle):
    """The compiled right-hand side the validation integrates against vehiclemodels' function itself."""
    from planner.validation import _compiled_kernels

    kernels = _compiled_kernels()
    assert kernels.rhs is not st_dynamics
    p = commonroad_vehicle(vehicle)
    record = kernels.parameters(p)
    x, u = _st_inputs_across_the_space(np.random.default_rng(11), 2000)
    for xi, ui in zip(x, u, strict=True):
        expected = st_dynamics(xi.tolist(), ui.tolist(), p)
        assert np.allclose(kernels.rhs(xi, ui, record), expected, rtol=1e-13, atol=1e-13), (xi, ui)


def test_compiled_tracking_is_the_interpreted_loop():
    """simulate_tracking's compiled loop against the same loop run by the interpreter on vehiclemodels' own
    functions, on plans of every primitive type, a failing plan and an aborted run."""
    found = _primitives_of_every_type(np.random.default_rng(3), per_type=1, v_range=(3.0, 25.0))
    plans = [_trajectory(group[0]) for group in found.values()] + [_curvature_jump(1.0 / BMW.r_turn)]
    p = st_parameters_for(BMW)
    for trajectory in plans:
        for abort in (math.inf, 0.3):
            compiled = simulate_tracking(trajectory, BMW, p, abort_lateral=abort)
            interpreted = simulate_tracking(trajectory, BMW, p, abort_lateral=abort, compiled=False)
            assert compiled.shape == interpreted.shape
            assert np.allclose(compiled, interpreted, rtol=1e-9, atol=1e-9)


def test_validation_falls_back_to_the_interpreter_when_numba_cannot_compile(monkeypatch):
    import primitives.compiled
    from planner import validation

    def refuse(**options):
        raise RuntimeError("no compiler here")

    monkeypatch.setattr(primitives.compiled, "njit", refuse)
    with pytest.warns(RuntimeWarning, match="cannot compile the ST model"):
        kernels = validation._compiled_kernels.__wrapped__()
    assert kernels is validation._INTERPRETED


# --- tracking -----------------------------------------------------------------------------------------------------


def test_straight_braking_is_tracked_exactly():
    start = State(0.0, 0.0, 0.3, 20.0, 0.0)
    primitive = extended_primitive(start, BMW, -1.0, 1)
    report = validate_trajectory(_open_scenario(start), _trajectory(primitive))
    assert report.passed and report.reason == ""
    assert report.max_lateral_error < 1e-9 and report.stop_position_error < 1e-6
    assert report.peak_acceleration == pytest.approx(BMW.a_max, rel=1e-6)
    # the shortcut for straight plans is what integrating the ST model gives: no lateral motion at all
    t_end = primitive.t_stop - 1e-3
    integrated = simulate_st(
        [0.0, 0.0, 0.0, 20.0, 0.3, 0.0, 0.0], [0.0, -BMW.a_max], t_end, commonroad_vehicle("bmw_320i")
    )
    planned = primitive.state_at(t_end)
    assert np.allclose(integrated[[0, 1, 3, 4]], [planned.x, planned.y, planned.v, planned.psi], atol=1e-9)
    assert integrated[2] == 0.0 and integrated[5] == 0.0 and integrated[6] == 0.0


def _primitives_of_every_type(rng, per_type: int = 3, v_range=(3.0, 14.0)):
    """Seeded random BMW primitives grouped by type A-I; starts on the friction limit give D, E, H."""
    found: dict[str, list] = {}
    for _ in range(20_000):
        v0 = rng.uniform(*v_range)
        b = -rng.uniform(0.1, 0.99)
        s = int(rng.choice([-1, 1]))
        limit = min(BMW.a_max * math.sqrt(1 - b * b) / v0, v0 / BMW.r_turn)
        fraction = rng.choice([rng.uniform(-1, 1), 1 - 1e-12])
        try:
            primitive = extended_primitive(State(0, 0, 0, v0, s * fraction * limit), BMW, b, s)
        except InadmissibleStartError:
            continue
        bucket = found.setdefault(primitive.kind, [])
        if len(bucket) < per_type:
            bucket.append(primitive)
        if len(found) == 9 and all(len(v) == per_type for v in found.values()):
            break
    return found


def test_every_primitive_type_is_tracked_within_the_thresholds():
    found = _primitives_of_every_type(np.random.default_rng(7))
    assert set(found) == set("ABCDEFGHI"), f"types found: {sorted(found)}"
    worst = {}
    for kind, primitives in found.items():
        for primitive in primitives:
            report = validate_trajectory(_open_scenario(primitive.start), _trajectory(primitive))
            assert report.passed, f"type {kind} {primitive}: {report.reason}"
            worst[kind] = max(worst.get(kind, 0.0), report.max_lateral_error)
    print("worst lateral error by type [m]:", {k: round(v, 3) for k, v in sorted(worst.items())})


def _curvature_jump(kappa_after: float, dt: float = 0.05, v0: float = 10.0, a: float = -1.0) -> np.ndarray:
    """A plan that brakes gently, straight for 0.5 s and then on curvature ``kappa_after`` [1/m] at once:
    (N, 6) t, x, y, psi, v, yaw_rate integrated by the trapezoidal rule."""
    t = np.arange(0.0, v0 / -a, dt)
    v = v0 + a * t
    yaw = v * np.where(t < 0.5, 0.0, kappa_after)
    psi = np.concatenate([[0.0], np.cumsum(0.5 * (yaw[1:] + yaw[:-1]) * dt)])
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] * np.cos(psi[1:]) + v[:-1] * np.cos(psi[:-1])) * dt)])
    y = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] * np.sin(psi[1:]) + v[:-1] * np.sin(psi[:-1])) * dt)])
    return np.column_stack([t, x, y, psi, v, yaw])


def test_a_curvature_jump_the_steering_cannot_follow_fails():
    # straight for 0.5 s, then suddenly the tightest circle while braking gently from 10 m/s
    trajectory = _curvature_jump(1.0 / BMW.r_turn)
    report = validate_trajectory(_open_scenario(State(0, 0, 0, 10.0, 0)), trajectory)
    assert not report.passed
    assert "lateral error" in report.reason and report.max_lateral_error > 0.5


def test_stopping_at_the_first_failure_gives_the_same_verdict_sooner():
    scenario = _open_scenario(State(0, 0, 0, 10.0, 0))
    failing = _curvature_jump(1.0 / BMW.r_turn)
    full, early = (validate_trajectory(scenario, failing, stop_at_failure=flag) for flag in (False, True))
    assert not full.passed and not early.passed and "simulation stopped there" in early.reason
    assert 0.5 < early.max_lateral_error <= full.max_lateral_error
    assert early.st_path[-1, 0] < full.st_path[-1, 0]  # it simulated less
    passing = _trajectory(extended_primitive(State(0, 0, 0, 10.0, 0.05), BMW, -0.8, 1))
    full, early = (validate_trajectory(scenario, passing, stop_at_failure=flag) for flag in (False, True))
    assert full.passed and early.passed
    assert early.max_lateral_error == full.max_lateral_error and len(early.st_path) == len(full.st_path)


def test_braking_harder_than_friction_allows_fails():
    dt, v0, a = 0.05, 15.0, -12.5  # 12.5 m/s^2 > 1.1 mu g = 11.3 m/s^2
    t = np.append(np.arange(0.0, v0 / -a, dt), v0 / -a)
    v = np.maximum(v0 + a * t, 0.0)
    trajectory = np.column_stack([t, v0 * t + 0.5 * a * t * t, 0 * t, 0 * t, v, 0 * t])
    report = validate_trajectory(_open_scenario(State(0, 0, 0, v0, 0)), trajectory)
    assert not report.passed
    assert "combined acceleration" in report.reason and report.planned_peak_acceleration > 12.0


def test_plan_clear_but_st_path_clipping_an_obstacle_fails():
    # a circle the plan avoids by construction but the ST vehicle, lagging behind a curvature jump, cuts
    trajectory = _curvature_jump(0.1)
    start = State(0, 0, 0, 10.0, 0)
    sim = simulate_tracking(trajectory, BMW, st_parameters_for(BMW))
    assert np.max(np.abs(sim[:, 7])) > 1.0
    # a small post where the ST vehicle is farthest off the plan (more than a footprint's width)
    assert np.max(np.abs(sim[:, 7])) > BMW.width
    k = int(np.argmax(np.abs(sim[:, 7])))
    post = sim[k, 1:3]
    obstacle = Obstacle("post", Circle(0.05), (ObstacleState(0.0, float(post[0]), float(post[1]), 0.0),))
    scenario = _open_scenario(start, obstacles=[obstacle])
    planned = check_trajectories(scenario, trajectory[:, 0], trajectory[None, :, 1:4])
    assert not planned.collides[0], "the plan itself must be clear"
    report = validate_trajectory(scenario, trajectory)
    assert not report.passed and not report.collision_free
    assert "hits post" in report.reason


def test_custom_vehicle_needs_st_parameters():
    custom = VehicleParams(a_max=9.0, r_turn=6.0, wheelbase=3.1, steer_rate_max=0.5, length=5.0, width=2.0)
    start = State(0, 0, 0, 10.0, 0.0)
    primitive = extended_primitive(start, custom, -1.0, 1)
    with pytest.raises(TrajectoryInputError, match="no ST parameters for a custom vehicle"):
        validate_trajectory(_open_scenario(start, vehicle=custom), _trajectory(primitive))
    report = validate_trajectory(
        _open_scenario(start, vehicle=custom), _trajectory(primitive), st_parameters=commonroad_vehicle("bmw_320i")
    )
    assert report.passed
    result = plan(_open_scenario(start, vehicle=custom), budget_ms=500)
    assert result.validation.passed is None and "no ST parameters" in result.validation.reason


def test_bad_trajectory_input_is_rejected():
    with pytest.raises(TrajectoryInputError, match=r"\(N >= 2, 6\)"):
        validate_trajectory(_open_scenario(State(0, 0, 0, 5, 0)), np.zeros((3, 4)))
    bad = np.zeros((3, 6))
    bad[:, 0] = [0.0, 0.1, 0.1]
    with pytest.raises(TrajectoryInputError, match="strictly increasing"):
        validate_trajectory(_open_scenario(State(0, 0, 0, 5, 0)), bad)


# --- the planner uses it ------------------------------------------------------------------------------------------


def test_planner_reports_validation_and_can_switch_it_off():
    scenario = load_library()["stopped-car-ahead-swerve-left"]
    result = plan(scenario, budget_ms=1000)
    assert result.status is PlanStatus.COLLISION_FREE
    validation = result.to_dict()["validation"]
    assert validation["model"] == "ST" and validation["passed"] is True
    assert validation["max_lateral_error"] <= 0.5 and validation["collision_free"] is True
    assert plan(scenario, budget_ms=200, validate=False).validation is None


@pytest.mark.parametrize(
    ("v", "kappa", "accel"),
    [(15.0, 0.02, 0.0), (20.0, 0.01, -5.0), (8.0, 0.1, -2.0), (25.0, 0.005, -9.8), (12.0, -0.05, -7.0)],
)
def test_steady_state_steering_makes_the_st_model_drive_the_curve(v, kappa, accel):
    """With the feed-forward steering angle, some slip angle keeps yaw rate v kappa and slip constant."""
    from scipy.optimize import brentq

    from planner.validation import _steady_state_steering

    p = commonroad_vehicle("bmw_320i")
    delta = float(_steady_state_steering(np.array([v]), np.array([kappa]), np.array([accel]), p, BMW.wheelbase)[0])

    def slip_rate(beta):
        return st_dynamics([0, 0, delta, v, 0, v * kappa, beta], [0.0, accel], p)[6]

    beta = brentq(slip_rate, -0.5, 0.5, xtol=1e-14)
    rates = st_dynamics([0, 0, delta, v, 0, v * kappa, beta], [0.0, accel], p)
    assert abs(rates[5]) < 1e-9 and abs(rates[6]) < 1e-12


# --- the plan's own limits: steering rate and turning radius ------------------------------------------------------


def test_planned_steering_rate_is_reported_and_judged():
    start = State(0.0, 0.0, 0.0, 12.0, 0.0)
    exact = _trajectory(extended_primitive(start, BMW, -0.5, 1))
    report = validate_trajectory(_open_scenario(start), exact)
    assert report.passed, report.reason
    assert report.steering_rate_limit == BMW.steer_rate_max
    # the exact rule steers at the limit, never beyond (differences of a constant rate are exact)
    assert 0.99 * BMW.steer_rate_max < report.planned_peak_steering_rate <= BMW.steer_rate_max * (1 + 1e-6)
    assert report.to_dict()["planned_peak_steering_rate"] == report.planned_peak_steering_rate
    # the paper's chord linearization of the same primitive steers faster than the vehicle can
    chord = _trajectory(extended_primitive(start, BMW, -0.5, 1, chords=1, t_rule="chord"))
    report = validate_trajectory(_open_scenario(start), chord)
    assert report.planned_peak_steering_rate > 1.01 * BMW.steer_rate_max
    assert not report.passed
    assert f"steering rate {report.planned_peak_steering_rate:.3f} rad/s exceeds steer_rate_max" in report.reason


def test_a_plan_tighter_than_the_turning_radius_fails():
    dt, v0, a, radius = 0.05, 3.0, -1.0, 0.5 * BMW.r_turn
    t = np.arange(0.0, v0 / -a, dt)
    v = v0 + a * t
    psi = (v0 * t + 0.5 * a * t * t) / radius
    trajectory = np.column_stack([t, radius * np.sin(psi), radius * (1 - np.cos(psi)), psi, v, v / radius])
    report = validate_trajectory(_open_scenario(State(0, 0, 0, v0, v0 / radius)), trajectory)
    assert not report.passed
    assert f"turning radius {radius:.3f} m is below r_turn = {BMW.r_turn:.3f} m" in report.reason
