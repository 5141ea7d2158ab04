"""ST validation benchmark: time per trajectory and the share of planner results that pass.

Plans the scenario library and a seeded generated set (validation off), then validates every collision-free
plan with the CommonRoad ST model, timing the simulation alone (compiled, and the same loop interpreted with
vehiclemodels' functions as they are: the baseline) and the whole check (with the collision check of the ST path
against a prebuilt world). Target: <= 10 ms for a 3 s trajectory; >= 99 % of collision-free results pass.

    .venv/bin/python -m bench.validation [--generated 200] [--budget-ms 100]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from planner import CollisionWorld, PlanStatus, plan
from planner.validation import simulate_tracking, st_parameters_for, validate_trajectory
from scenarios import follower_ids, generate_scenarios, load_library


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--generated", type=int, default=200)
    parser.add_argument("--budget-ms", type=float, default=100.0)
    args = parser.parse_args()

    scenarios = list(load_library().values()) + generate_scenarios(seed=2026, count=args.generated)
    sim_ms, interpreted_ms, total_ms, durations, curved, passed, failures = [], [], [], [], [], [], []
    for scenario in scenarios:
        result = plan(scenario, budget_ms=args.budget_ms, validate=False)
        if result.status is not PlanStatus.COLLISION_FREE or len(result.trajectory) < 2:
            continue
        st_params = st_parameters_for(scenario.vehicle, scenario.vehicle_preset)
        world = CollisionWorld.from_scenario(scenario, exclude_ids=follower_ids(scenario))
        # the obstacle side on the plan's time grid, as the planner prepares it in its setup
        dt = float(result.trajectory[1, 0] - result.trajectory[0, 0])
        world.prepare(dt, result.trajectory[-1, 0] + 2.0)  # the ST path may stop a little later than the plan
        start = time.perf_counter()
        simulate_tracking(result.trajectory, scenario.vehicle, st_params)
        sim_ms.append((time.perf_counter() - start) * 1000.0)
        start = time.perf_counter()
        simulate_tracking(result.trajectory, scenario.vehicle, st_params, compiled=False)
        interpreted_ms.append((time.perf_counter() - start) * 1000.0)
        start = time.perf_counter()
        report = validate_trajectory(scenario, result, world=world)
        total_ms.append((time.perf_counter() - start) * 1000.0)
        durations.append(float(result.trajectory[-1, 0]))
        curved.append(bool(np.any(result.trajectory[:, 5])))  # straight plans skip the integration
        passed.append(report.passed)
        if not report.passed:
            failures.append((scenario.name, report.reason))

    durations_a = np.array(durations)
    per_3s_sim = np.array(sim_ms) / durations_a * 3.0
    per_3s_interpreted = np.array(interpreted_ms) / durations_a * 3.0
    curved = np.array(curved)
    per_3s_total = np.array(total_ms) / durations_a * 3.0
    print(f"validated {len(passed)} collision-free plans ({len(scenarios)} scenarios, budget {args.budget_ms} ms)")
    print(f"trajectory duration: median {statistics.median(durations):.2f} s, max {max(durations):.2f} s")
    print(
        f"ST simulation:    median {statistics.median(sim_ms):.2f} ms per trajectory, "
        f"{np.median(per_3s_sim):.2f} ms per 3 s of trajectory"
    )
    print(
        f"  interpreted:    median {statistics.median(interpreted_ms):.2f} ms per trajectory, "
        f"{np.median(per_3s_interpreted):.2f} ms per 3 s; compiled x{np.median(per_3s_interpreted / per_3s_sim):.1f} "
        f"faster (median ratio per plan; curved plans only: "
        f"x{np.median(per_3s_interpreted[curved] / per_3s_sim[curved]):.1f})"
    )
    print(
        f"whole validation: median {statistics.median(total_ms):.2f} ms per trajectory, "
        f"{np.median(per_3s_total):.2f} ms per 3 s (incl. the collision check of the ST path)"
    )
    print(
        f"pass rate of plans made without validation: {100.0 * sum(passed) / max(1, len(passed)):.1f} % "
        f"({len(passed) - sum(passed)} failed)"
    )
    for name, reason in failures[:10]:
        print(f"  failed: {name}: {reason}")


if __name__ == "__main__":
    main()
