"""A pytest plugin for outside planners: test your planner's trajectories against this project's checks.

Registered through the ``pytest11`` entry point ``failsafe`` (installed with the package): its fixtures are
available in every test session of the environment.

Fixtures
--------
failsafe_library : dict of name -> scenarios.Scenario
    The 23 library scenarios (session scope).
failsafe_generated : callable ``(seed=0, count=10, **generator options) -> list of Scenario``
    Seeded random scenarios (``scenarios.generate_scenarios``).

Assertions (import them: ``from failsafe_pytest import assert_collision_free, assert_verified, assert_drivable``)
-------------------------------------------------------------------------------------------------------------
Each takes a scenario and a trajectory (an ``(N, 6)`` array of t [s] from 0, x [m], y [m], psi [rad], v [m/s],
yaw_rate [rad/s], optionally a 7th column of acceleration [m/s^2]; a plan-result or trajectory dict; a
``PlanResult``) and raises ``AssertionError`` with a message that says what is wrong, where and when.
"""

from __future__ import annotations

import math
from typing import Any

import pytest

__all__ = ["assert_collision_free", "assert_drivable", "assert_verified"]


def _track(scenario, trajectory: Any):
    from planner.verify import read_intended

    try:
        return read_intended(trajectory, "trajectory")
    except ValueError as error:  # FailsafeError is a ValueError: a malformed trajectory fails the test, readably
        raise AssertionError(f"{scenario.name}: not a trajectory: {error}") from None


def assert_collision_free(scenario, trajectory: Any, *, count_followers: bool = False) -> None:
    """Assert that ``trajectory`` touches no obstacle and stays on the road (the planner's collision check).

    The planner's rules apply: vehicles behind the ego at t = 0 (followers) do not count unless
    ``count_followers``; nor does a contact that starts when the ego already stands still.
    """
    from planner.options import PlanOptions
    from planner.verify import _check_intended

    track = _track(scenario, trajectory)
    if abs(track.trajectory[0, 0]) > 1e-9:
        raise AssertionError(f"{scenario.name}: the trajectory must start at t = 0 s, not {track.trajectory[0, 0]!r}")
    findings = _check_intended(
        scenario, track, PlanOptions(count_followers=count_followers), float(track.trajectory[-1, 0])
    )
    collision = findings.collision
    if collision is not None:
        where = "leaves the road" if collision.obstacle_id == "road" else f"hits obstacle {collision.obstacle_id!r}"
        state = track.state_at(collision.time)
        raise AssertionError(
            f"{scenario.name}: the trajectory {where} at t = {collision.time:.3f} s (the sample interval from there; "
            f"ego at x = {state.x:.2f} m, y = {state.y:.2f} m, v = {state.v:.2f} m/s)"
        )


def assert_verified(scenario, trajectory: Any, *, cycle_s: float = 0.2, budget_ms: float = 1000.0, **options) -> None:
    """Assert that the first ``cycle_s`` [s] of ``trajectory`` is verified (``planner.verify``).

    Verified: clear and within the vehicle's limits up to there, with a clear fail-safe from its end.
    """
    from planner import verify

    track = _track(scenario, trajectory)
    try:
        answer = verify(scenario, track.trajectory, cycle_s=cycle_s, budget_ms=budget_ms, **options)
    except ValueError as error:
        raise AssertionError(f"{scenario.name}: cannot verify: {error}") from None
    if not answer.verified:
        raise AssertionError(f"{scenario.name}: not verified at t = {answer.branch_time:g} s: {answer.reason}")


def assert_drivable(scenario, trajectory: Any) -> None:
    """Assert that the CommonRoad single-track (ST) model can follow ``trajectory``.

    The check is ``planner.validate_trajectory``: tracking error, friction, turning radius, steering rate, a clear
    ST path.
    """
    from planner import validate_trajectory

    track = _track(scenario, trajectory)
    try:
        report = validate_trajectory(scenario, track.trajectory)
    except ValueError as error:
        raise AssertionError(f"{scenario.name}: cannot validate: {error}") from None
    if report.passed is False:
        raise AssertionError(f"{scenario.name}: not drivable by the ST model: {report.reason}")
    if report.passed is None:
        raise AssertionError(f"{scenario.name}: the ST validation did not run: {report.reason}")
    if not math.isfinite(report.max_lateral_error):
        raise AssertionError(f"{scenario.name}: the ST simulation diverged")


@pytest.fixture(scope="session")
def failsafe_library():
    """Load the library scenarios, by name."""
    from scenarios import library_paths, load_scenario

    return {path.stem: load_scenario(path) for path in library_paths()}


@pytest.fixture(scope="session")
def failsafe_generated():
    """Return a factory of seeded random scenarios: ``failsafe_generated(seed=0, count=10, **options)``."""
    from scenarios import generate_scenarios

    def make(seed: int = 0, count: int = 10, **options):
        return generate_scenarios(seed, count, **options)

    return make
