"""Benchmark of set-based prediction: time of ``predict_occupancy`` and the tightness of its occupancies.

    .venv/bin/python -m bench.prediction [--repeats 15]

Speed: the largest CommonRoad scenario of data/commonroad, USA_US101-23_1_T-1, cut to its first 50 moving
obstacles; 5 s horizon, 0.1 s intervals, defaults (lane following on).  Medians of ``--repeats`` runs of wall and
CPU time; the first (cold) call is reported on its own (it builds the lanes' and the road's convex pieces, which
later calls of the same scenario reuse, and loads the compiled kernels).

Tightness, per obstacle type, over the CommonRoad files of data/commonroad and 20 generated scenarios: the area
of each moving obstacle's occupancy of the last interval [4.9, 5] s relative to (a) the acceleration circle alone
(the same prediction with v_max, no_reversing, on_road and lane_following off) and (b) the recorded footprint
(the body at the recorded poses over the same interval, where recorded); the medians over obstacles.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import shapely

from scenarios import generate_scenarios, predict_occupancy
from scenarios.commonroad import load_commonroad

COMMONROAD_DIR = Path(__file__).resolve().parents[1] / "data" / "commonroad"
HORIZON, DT = 5.0, 0.1
CIRCLE_ONLY = {"v_max": None, "no_reversing": False, "on_road": False, "lane_following": False}


def speed(repeats: int) -> dict:
    scenario = load_commonroad(COMMONROAD_DIR / "USA_US101-23_1_T-1.xml")
    moving = tuple(o for o in scenario.obstacles if not o.is_static)[:50]
    scenario = replace(scenario, obstacles=moving)
    start = time.perf_counter()
    prediction = predict_occupancy(scenario, HORIZON, DT)
    cold = time.perf_counter() - start
    walls, cpus = [], []
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        predict_occupancy(scenario, HORIZON, DT)
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    lanes = sum(o.assumptions["lane_following"] for o in prediction.obstacles)
    return {
        "obstacles": len(moving),
        "lane_following": lanes,
        "intervals": len(prediction.obstacles[0].t0),
        "cold_ms": 1e3 * cold,
        "wall_ms": 1e3 * float(np.median(walls)),
        "cpu_ms": 1e3 * float(np.median(cpus)),
    }


def _recorded_footprint(obstacle, t0: float, t1: float):
    times = np.linspace(t0, t1, 11)
    _poses, present = obstacle.poses_at(times)
    if not present.all():
        return None
    return shapely.union_all([obstacle.world_polygon_at(float(t)) for t in times])


def tightness() -> dict[str, dict[str, float]]:
    scenarios = [load_commonroad(p) for p in sorted(COMMONROAD_DIR.glob("*.xml"))]
    scenarios += list(generate_scenarios(11, 20))
    rows: dict[str, list[tuple[float, float | None]]] = {}
    for scenario in scenarios:
        full = predict_occupancy(scenario, HORIZON, DT)
        circle = predict_occupancy(scenario, HORIZON, DT, assumptions=CIRCLE_ONLY)
        for obstacle, a, b in zip(scenario.obstacles, full.obstacles, circle.obstacles, strict=True):
            if a.static or a.geometries[-1].is_empty:
                continue
            area = a.geometries[-1].area
            recorded = _recorded_footprint(obstacle, float(a.t0[-1]), float(a.t1[-1]))
            ratio_recorded = area / recorded.area if recorded is not None else None
            rows.setdefault(a.type, []).append((area / b.geometries[-1].area, ratio_recorded))
    table = {}
    for kind, values in sorted(rows.items()):
        to_circle = [v[0] for v in values]
        to_recorded = [v[1] for v in values if v[1] is not None]
        table[kind] = {
            "obstacles": len(values),
            "vs_circle": float(np.median(to_circle)),
            "vs_recorded": float(np.median(to_recorded)) if to_recorded else float("nan"),
            "recorded_n": len(to_recorded),
        }
    return table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    result = speed(args.repeats)
    print(
        f"predict_occupancy, USA_US101-23 cut to {result['obstacles']} moving obstacles "
        f"({result['lane_following']} with lane following), {result['intervals']} intervals of {DT} s:"
    )
    print(
        f"  median of {args.repeats}: wall {result['wall_ms']:.1f} ms, CPU {result['cpu_ms']:.1f} ms; "
        f"first call {result['cold_ms']:.0f} ms"
    )
    print("\ntightness of the last interval [4.9, 5] s (medians over moving obstacles):")
    print(f"  {'type':10s} {'obstacles':>9s} {'area / circle':>14s} {'area / recorded':>16s}")
    for kind, row in tightness().items():
        print(
            f"  {kind:10s} {row['obstacles']:9d} {row['vs_circle']:14.3f} "
            f"{row['vs_recorded']:16.1f} (n={row['recorded_n']})"
        )


if __name__ == "__main__":
    main()
