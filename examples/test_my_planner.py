"""An outside planner tested against failsafe (the pytest plugin comes with ``pip install failsafe``).

Run: ``pytest examples/test_my_planner.py``.  Replace ``my_planner`` by yours: it takes a scenario and returns
an (N, 6) trajectory t [s] from 0, x [m], y [m], psi [rad], v [m/s], yaw_rate [rad/s] from the initial state.
"""

import math

import numpy as np
import pytest

from failsafe_pytest import assert_collision_free, assert_drivable, assert_verified


def my_planner(scenario, deceleration=8.0, dt=0.05):
    """Brake straight ahead to a stop (a stand-in for your planner)."""
    start = scenario.initial_state
    t_stop = start.v / deceleration
    t = np.arange(0.0, t_stop + dt, dt)
    moving = np.minimum(t, t_stop)
    s = start.v * moving - 0.5 * deceleration * moving**2
    return np.column_stack(
        [
            t,
            start.x + math.cos(start.psi) * s,
            start.y + math.sin(start.psi) * s,
            np.full_like(t, start.psi),
            start.v - deceleration * moving,
            np.zeros_like(t),
        ]
    )


def test_braking_clears_the_stopped_car(failsafe_library):
    """Braking in lane stops short of the car: clear, drivable and verified."""
    scenario = failsafe_library["stopped-car-ahead"]
    trajectory = my_planner(scenario)
    assert_collision_free(scenario, trajectory)
    assert_drivable(scenario, trajectory)
    assert_verified(scenario, trajectory, cycle_s=0.2)


@pytest.mark.parametrize("index", range(3))
def test_generated_scenarios_start_verified(failsafe_generated, index):
    """On empty straight roads the first cycle of braking is verified."""
    scenario = failsafe_generated(seed=1, count=3, density=0.0, curve_fraction=0.0)[index]
    assert_verified(scenario, my_planner(scenario), cycle_s=0.2)
