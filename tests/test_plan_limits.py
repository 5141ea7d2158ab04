"""Every plan the planner returns keeps the vehicle's limits: friction circle, turning radius, steering rate.

Checked on the returned trajectory itself (t, x, y, psi, v, yaw_rate samples), independently of how it was
built: the steering angle is the kinematic delta = atan(wheelbase * yaw_rate / v); with the exact T rule (the
default) its rate never exceeds steer_rate_max.  Plans are bounded by a node limit (max_expansions), not the
clock, so the set of plans is the same on a busy machine.
"""

from __future__ import annotations

import numpy as np
import pytest

from planner import ActionSet, PlanOptions, PlanOptionsError, PlanStatus, plan
from scenarios import generate_scenarios, load_library

RELATIVE = 1e-6  # the bound
LIBRARY = load_library()
GENERATED = generate_scenarios(seed=2026, count=40)
OPTIONS = {"budget_ms": 60_000.0, "max_expansions": 120, "validate": False}


def limit_excess(scenario, result) -> dict[str, float]:
    """Largest relative excess over each limit along the plan (<= 0 within it); one entry per limit."""
    params, traj = scenario.vehicle, result.trajectory
    t, v, yaw = traj[:, 0], traj[:, 4], traj[:, 5]
    edges = np.cumsum([0.0] + [step.duration for step in result.primitives])
    # the braking factor in force on each sample interval (the last primitive runs to the stop)
    owner = np.clip(np.searchsorted(edges, 0.5 * (t[1:] + t[:-1]), side="right") - 1, 0, len(result.primitives) - 1)
    b = np.array([result.primitives[k].b for k in owner])
    a_lon = b * params.a_max
    combined = np.hypot(a_lon, np.maximum(np.abs(yaw[1:] * v[1:]), np.abs(yaw[:-1] * v[:-1])))
    moving = v > 0.0
    kappa = np.abs(yaw[moving]) / v[moving]
    delta = np.arctan(params.wheelbase * yaw[moving] / v[moving])
    dt = np.diff(t[moving])
    rate = np.abs(np.diff(delta)) / dt
    rounding = 1e-12 * (1.0 + np.abs(delta[1:])) / dt  # of yaw_rate / v, made large by the short steps only
    return {
        "friction": float(np.max(combined / params.a_max - 1.0)),
        "radius": float(np.max(kappa * params.r_turn - 1.0, initial=-1.0)),
        "steering_rate": float(np.max((rate - rounding) / params.steer_rate_max - 1.0, initial=-1.0)),
    }


def _check(scenario, result) -> dict[str, float]:
    assert result.status in (PlanStatus.COLLISION_FREE, PlanStatus.IMPACT_MINIMIZED), result.reason
    excess = limit_excess(scenario, result)
    for name, value in excess.items():
        assert value <= RELATIVE, f"{scenario.name}: {name} exceeded by {value:.3e} (relative)"
    return excess


@pytest.mark.parametrize("name", sorted(LIBRARY))
def test_library_plans_keep_every_limit(name):
    scenario = LIBRARY[name]
    result = plan(scenario, **{**OPTIONS, "max_expansions": 300, "validate": True})
    _check(scenario, result)
    validation = result.validation
    assert validation.planned_peak_steering_rate <= scenario.vehicle.steer_rate_max * (1 + RELATIVE)
    assert validation.steering_rate_limit == scenario.vehicle.steer_rate_max


def test_generated_plans_keep_every_limit():
    worst = {"friction": -1.0, "radius": -1.0, "steering_rate": -1.0}
    steered = 0
    for scenario in GENERATED:
        result = plan(scenario, **OPTIONS)
        excess = _check(scenario, result)
        worst = {name: max(worst[name], excess[name]) for name in worst}
        steered += bool(np.any(result.trajectory[:, 5] != 0.0))
    print(f"generated plans ({steered} of {len(GENERATED)} steer): largest relative excess {worst}")
    assert steered > 0  # the set tests the steering-rate limit at all


@pytest.mark.parametrize("name", ["stopped-car-ahead-swerve-left", "oncoming-in-curve", "friction-limit-start"])
def test_ompl_plans_keep_every_limit(name):
    """The OMPL backend concatenates the same primitives: its plans (whichever it finds in its budget) too."""
    scenario = LIBRARY[name]
    result = plan(scenario, planner="ompl", budget_ms=2000.0, seed=1, validate=False)
    # a time-budgeted search: on a busy machine it may find nothing to check (its result says so, not a limit)
    assert result.status is not PlanStatus.NO_SOLUTION or result.trajectory.shape[0] <= 1, result.reason
    if result.trajectory.shape[0] > 1:
        excess = limit_excess(scenario, result)
        assert max(excess.values()) <= RELATIVE, excess


def test_the_chord_rule_is_what_broke_the_steering_rate():
    """The same search with the paper's linearization exceeds the steering rate in some plan (this test's
    check can fail); the exact rule, the default, does not (above)."""
    worst = -1.0
    for scenario in list(LIBRARY.values()):
        result = plan(scenario, **{**OPTIONS, "t_rule": "chord"})
        worst = max(worst, limit_excess(scenario, result)["steering_rate"])
    assert worst > 0.1


def test_the_exact_rule_is_the_planners_default():
    assert (ActionSet().t_rule, ActionSet().chords) == ("exact", None)
    assert (PlanOptions().actions.t_rule, PlanOptions().actions.chords) == ("exact", None)
    assert (ActionSet(chords=3).t_rule, ActionSet(chords=3).chords) == ("chord", 3)  # chords alone: the chord rule
    assert ActionSet(t_rule="chord").chords == 1
    assert PlanOptions.from_kwargs(chords=2).actions.t_rule == "chord"
    assert PlanOptions.from_kwargs(t_rule="chord").actions.chords == 1
    with pytest.raises(PlanOptionsError, match="chords applies only to t_rule 'chord'") as error:
        ActionSet(t_rule="exact", chords=2)
    assert (error.value.field, error.value.value) == ("chords", 2)
    with pytest.raises(PlanOptionsError, match="t_rule must be one of 'exact', 'chord', got 'fresnel'"):
        PlanOptions.from_kwargs(t_rule="fresnel")
