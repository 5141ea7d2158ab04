"""The tree planner: library outcomes, an independent dense re-check, model limits, budget, determinism, errors."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import shapely

from planner import ActionSet, PlanOptionsError, PlanStatus, Termination, plan
from primitives import State, extended_primitive
from scenarios import follower_ids, library_paths, load_library, load_scenario

LIBRARY = load_library()
LIBRARY_BUDGET_MS = 2000.0
FINE_STEPS = 10  # sub-steps per trajectory sample in the dense re-check


@pytest.fixture(scope="module")
def library_results():
    return {
        name: plan(scenario, budget_ms=LIBRARY_BUDGET_MS, max_expansions=300)
        for name, scenario in sorted(LIBRARY.items())
    }


def _reconstruct(scenario, result, times):
    """The plan's trajectory rebuilt from its primitives alone at ``times`` [s]: (M, 6) t, state."""
    state = scenario.initial_state
    out = np.empty((len(times), 6))
    out[:, 0] = times
    t0 = 0.0
    for i, step in enumerate(result.primitives):
        primitive = extended_primitive(state, scenario.vehicle, step.b, step.s)
        duration = min(step.duration, primitive.t_stop)
        last = i == len(result.primitives) - 1
        inside = (times >= t0) & ((times <= t0 + duration) if last else (times < t0 + duration))
        out[inside, 1:] = primitive.states(times[inside] - t0)
        end = primitive.state_at(duration)
        state = end if end.v > 0 else None
        t0 += duration
    return out


def _dense_clear(scenario, trajectory):
    """Independent check with shapely at fine time steps: (clear of obstacles until the stop, inside the road)."""
    length, width = scenario.vehicle.length, scenario.vehicle.width
    t = trajectory[:, 0]
    corners = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]]) * [length, width]
    cos, sin = np.cos(trajectory[:, 3]), np.sin(trajectory[:, 3])
    xs = trajectory[:, 1, None] + corners[None, :, 0] * cos[:, None] - corners[None, :, 1] * sin[:, None]
    ys = trajectory[:, 2, None] + corners[None, :, 0] * sin[:, None] + corners[None, :, 1] * cos[:, None]
    footprints = shapely.polygons(np.stack([xs, ys], axis=-1))
    excluded = follower_ids(scenario)
    for obstacle in scenario.obstacles:
        if obstacle.id in excluded:
            continue
        poses, present = obstacle.poses_at(t)
        local = obstacle.shape.local_polygon()
        for i in np.flatnonzero(present):
            moved = shapely.affinity.translate(
                shapely.affinity.rotate(local, poses[i, 2], origin=(0, 0), use_radians=True), poses[i, 0], poses[i, 1]
            )
            if moved.intersects(footprints[i]):
                return False, f"hits {obstacle.id} at t = {t[i]:.3f} s"
    if scenario.road is not None:
        inside = shapely.covers(scenario.road.geometry, footprints)
        if not inside.all():
            return False, f"leaves the road at t = {t[np.argmin(inside)]:.3f} s"
    return True, ""


def _lateral_offset(scenario, result) -> float:
    """Stop position's offset to the left of the start heading [m]."""
    start = scenario.initial_state
    stop = result.trajectory[-1]
    return float(-np.sin(start.psi) * (stop[1] - start.x) + np.cos(start.psi) * (stop[2] - start.y))


@pytest.mark.parametrize("name", sorted(LIBRARY))
def test_library_outcome_matches_expectation(library_results, name):
    scenario, result = LIBRARY[name], library_results[name]
    expected = scenario.expected or {}
    if expected.get("status") == "collision_free":
        assert result.status is PlanStatus.COLLISION_FREE, f"{name}: {result.status}, {result.contact}"
    else:  # impact expected: a verified clear stop would beat it (checked in the dense test below)
        assert result.status in (PlanStatus.IMPACT_MINIMIZED, PlanStatus.COLLISION_FREE)
    if result.status is PlanStatus.IMPACT_MINIMIZED:
        assert result.contact is not None and result.contact.speed >= 0.0
        assert 0.0 <= result.contact.time <= result.trajectory[-1, 0]
        assert result.contact.obstacle_id in {o.id for o in scenario.obstacles} | {"road"}
    swerve = expected.get("swerve")
    if result.status is PlanStatus.COLLISION_FREE and swerve in ("left", "right"):
        offset = _lateral_offset(scenario, result)
        assert (offset > 0.2) if swerve == "left" else (offset < -0.2), f"{name}: lateral offset {offset:.2f} m"


@pytest.mark.parametrize("name", sorted(LIBRARY))
def test_collision_free_plans_pass_an_independent_dense_check(library_results, name):
    scenario, result = LIBRARY[name], library_results[name]
    if result.status is not PlanStatus.COLLISION_FREE:
        pytest.skip("not a collision-free plan")  # the impact cases are asserted in the test above
    t = result.trajectory[:, 0]
    fine_t = np.append(np.linspace(t[:-1], t[1:], FINE_STEPS, endpoint=False, axis=1).ravel(), t[-1])
    clear, why = _dense_clear(scenario, _reconstruct(scenario, result, fine_t))
    assert clear, f"{name}: {why}"
    # the reported samples lie on the primitives' trajectory
    assert np.allclose(_reconstruct(scenario, result, t)[:, 1:4], result.trajectory[:, 1:4], atol=1e-6)


@pytest.mark.parametrize("name", sorted(LIBRARY))
def test_plans_start_at_the_initial_state_respect_limits_and_stop(library_results, name):
    scenario, result = LIBRARY[name], library_results[name]
    params, traj = scenario.vehicle, result.trajectory
    start = scenario.initial_state
    assert np.allclose(traj[0, 1:5], [start.x, start.y, start.psi, start.v], atol=1e-12)
    assert traj[-1, 4] == 0.0 and traj[-1, 5] == 0.0
    assert np.all(np.diff(traj[:, 0]) > 0)
    assert np.all(np.diff(traj[:, 4]) <= 1e-12)  # braking only
    total = sum(step.duration for step in result.primitives)
    assert traj[-1, 0] == pytest.approx(total, abs=1e-9)
    t_edges = np.cumsum([0.0] + [step.duration for step in result.primitives])
    for step, lo, hi in zip(result.primitives, t_edges[:-1], t_edges[1:], strict=True):
        assert step.b in ActionSet().b_values and step.s in (1, -1)
        inside = (traj[:, 0] > lo + 1e-9) & (traj[:, 0] < hi - 1e-9) & (traj[:, 4] > 0)
        lateral = np.abs(traj[inside, 5]) * traj[inside, 4]
        assert np.all(lateral <= params.a_max * np.sqrt(1 - step.b**2) * (1 + 1e-9) + 1e-12)
        assert np.all(np.abs(traj[inside, 5]) / traj[inside, 4] <= (1 + 1e-9) / params.r_turn)


def test_impossible_scenarios_minimize_the_contact_speed(library_results):
    result = library_results["stopped-car-too-close"]
    assert result.status is PlanStatus.IMPACT_MINIMIZED
    # straight full braking reaches the car at a higher speed than the chosen plan, or at the same speed
    scenario = LIBRARY["stopped-car-too-close"]
    straight = plan(scenario, b_values=(-1.0,), steering=(1,), max_depth=0, budget_ms=1000)
    assert straight.status is PlanStatus.IMPACT_MINIMIZED
    assert result.contact.speed <= straight.contact.speed + 1e-9


def test_timing_reports_when_the_first_clear_solution_was_found(library_results):
    clear = library_results["stopped-car-ahead-swerve-left"]
    assert clear.status is PlanStatus.COLLISION_FREE and clear.validation["passed"]
    assert 0.0 < clear.timing_ms["first_solution"] <= clear.timing_ms["search"] <= clear.timing_ms["total"]
    assert 1 <= clear.stats["first_solution_expansions"] <= clear.stats["expansions"]
    # no clear stop at all: nothing to time
    assert "first_solution" not in library_results["stopped-car-too-close"].timing_ms


def test_results_are_deterministic():
    scenario = LIBRARY["stopped-car-ahead-swerve-left"]
    options = {"budget_ms": 60_000.0, "max_expansions": 25}
    first, second = plan(scenario, **options), plan(scenario, **options)
    assert first.termination in (Termination.EXPANSION_LIMIT, Termination.OPTIMAL)
    a, b = first.to_dict(), second.to_dict()
    for d in (a, b):
        d.pop("timing_ms")
    assert a == b


def test_budget_is_honoured():
    scenario = LIBRARY["highway-debris-swerve"]
    plan(scenario, budget_ms=10.0)  # loads the compiled kernels (the setup's part, see the test below)
    # a search that does not finish quickly: six b values, three durations, depth 6 (~2,000 expansions in 2 s)
    slow = {
        "max_depth": 6,
        "durations": (0.2, 0.4, 0.6),
        "b_values": (-1.0, -0.95, -0.9, -0.8, -0.7, -0.6),
        "max_expansions": 100_000,
    }
    for budget_ms in (30.0, 120.0):
        start = time.perf_counter()
        result = plan(scenario, budget_ms=budget_ms, **slow)
        elapsed = (time.perf_counter() - start) * 1000.0
        assert result.termination is Termination.TIMEOUT
        # one expansion that started before the deadline may finish after it: bounded overhead
        assert elapsed <= budget_ms + 150.0, f"{elapsed:.1f} ms for a {budget_ms} ms budget"
        assert result.status in (PlanStatus.COLLISION_FREE, PlanStatus.IMPACT_MINIMIZED)


def test_no_garbage_collection_inside_the_budget(monkeypatch):
    """A full collection of a long-running process takes tens of ms: plan() pauses it for the search and
    leaves the collector as the caller had it."""
    import gc

    from planner import tree

    enabled_in_solve = []
    solve = tree.TreePlanner.solve

    def recording_solve(self, budget):
        enabled_in_solve.append(gc.isenabled())
        return solve(self, budget)

    monkeypatch.setattr(tree.TreePlanner, "solve", recording_solve)
    scenario = LIBRARY["stopped-car-ahead"]
    plan(scenario, budget_ms=50.0)
    assert enabled_in_solve == [False] and gc.isenabled()
    gc.disable()
    try:
        plan(scenario, budget_ms=50.0)
        assert not gc.isenabled()
    finally:
        gc.enable()


def test_the_first_plan_of_a_process_honours_its_budget():
    # the compiled kernels load on first use (~0.3 s): in the setup, not inside the first budget
    code = (
        "import json; from planner import plan; from scenarios import load_library; "
        "r = plan(load_library()['boxed-in-no-escape'], budget_ms=50.0); print(json.dumps(r.timing_ms))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    timing = json.loads(out.stdout.strip().splitlines()[-1])
    assert timing["total"] <= 50.0 + 30.0, timing


def test_an_exhausted_coarse_search_is_refined_with_shorter_edges():
    from scenarios import generate_scenarios

    # generated scenario 94: the default edges (0.3, 0.6 s) leave no clear stop; two thirds of them find one
    scenario = generate_scenarios(seed=2026, count=95)[94]
    coarse = plan(scenario, refine=False, budget_ms=2000.0)
    assert coarse.status is PlanStatus.IMPACT_MINIMIZED and coarse.termination is Termination.EXHAUSTED
    refined = plan(scenario, budget_ms=2000.0)
    assert refined.stats["refined"] == 1 and refined.status is PlanStatus.COLLISION_FREE
    durations = {round(p.duration, 9) for p in refined.primitives[:-1]}
    assert durations <= {0.2, 0.4, 0.6} and durations & {0.2, 0.4}
    # (the ST model cannot follow this zig-zag: reported honestly)
    assert refined.validation["passed"] is False
    first = plan(LIBRARY["stopped-car-ahead-swerve-left"], budget_ms=2000.0)
    assert first.status is PlanStatus.COLLISION_FREE and first.stats["refined"] == 0


def test_inadmissible_start_gives_no_solution_with_reason():
    scenario = LIBRARY["stopped-car-ahead"]
    spinning = replace(scenario, initial_state=State(0.0, 0.0, 0.0, 16.0, 1.5))  # 24 m/s^2 lateral
    result = plan(spinning, budget_ms=100)
    assert result.status is PlanStatus.NO_SOLUTION
    assert "inadmissible" in result.reason and "yaw_rate" in result.reason
    assert result.to_dict()["trajectory"]["t"] == []


def test_custom_action_set_and_weights_are_used():
    scenario = LIBRARY["stopped-car-ahead"]
    result = plan(scenario, b_values=(-0.9,), steering=(-1,), durations=(0.5,), max_depth=1, budget_ms=2000)
    assert all(step.b == -0.9 and step.s == -1 for step in result.primitives)
    with pytest.raises(PlanOptionsError, match=r"b_values\[0\] must be in \[-1, 0\), got 0.5"):
        plan(scenario, b_values=(0.5,))
    with pytest.raises(PlanOptionsError, match=r"unknown option\(s\) \['bogus'\]"):
        plan(scenario, bogus=1)
    with pytest.raises(PlanOptionsError, match=r"durations\[0\] = 0.33 s must be a positive multiple of dt"):
        plan(scenario, durations=(0.33,))
    with pytest.raises(PlanOptionsError, match=r"weights.time must be > 0"):
        plan(scenario, weights={"time": 0.0})
    with pytest.raises(PlanOptionsError, match=r"refine must be true or false, got 'yes'"):
        plan(scenario, refine="yes")
    assert ActionSet().refined(0.05).durations == (0.2, 0.4, 0.6)
    assert ActionSet(durations=(0.1, 0.3)).refined(0.1).durations == (0.1, 0.2, 0.3)
    assert ActionSet(durations=(0.05,)).refined(0.05) is None  # nothing finer on the dt grid


def test_plan_cli_prints_the_result_json(tmp_path):
    path = next(p for p in library_paths() if p.stem == "pedestrian-stepping-out")
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "failsafe_cli.main",
            "plan",
            str(path),
            "--budget-ms",
            "500",
            "--plot",
            str(tmp_path / "plan.png"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["status"] == "collision_free"
    assert set(result) >= {"status", "trajectory", "primitives", "stop_state", "min_clearance", "timing_ms"}
    assert result["stop_state"]["v"] == 0.0
    assert (tmp_path / "plan.png").stat().st_size > 10_000


def test_plan_cli_rejects_a_bad_file_in_one_line(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps(
            {
                "format_version": 1,
                "name": "x",
                "vehicle": {"preset": "bmw_320i"},
                "initial_state": {"x": 0, "y": 0, "psi": 0, "v": -3, "yaw_rate": 0},
            }
        )
    )
    done = subprocess.run(
        [sys.executable, "-m", "failsafe_cli.main", "plan", str(bad)], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and done.stderr.startswith("error: cannot load scenario")


def test_commonroad_scenario_plans(tmp_path):
    folder = Path(__file__).resolve().parents[1] / "data" / "commonroad"
    scenario = load_scenario(folder / "ZAM_Tutorial-1_1_T-1.xml")
    result = plan(scenario, budget_ms=500)
    assert result.status in (PlanStatus.COLLISION_FREE, PlanStatus.IMPACT_MINIMIZED)
    assert result.trajectory[-1, 4] == 0.0
