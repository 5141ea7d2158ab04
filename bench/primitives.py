"""Reproduce the paper's Table II on this machine: closed form against vectorized CTRA.

1000 stop states (1000 b values evenly over [-1, -0.1], one start, s = +1) and 1000 trajectories of 250 samples,
for v0 = 5, 10 and 20 m/s; CTRA steps at dt = 0.01112 s.  Parameters as in the paper (a_max = 10 m/s^2,
r_turn = 12.5 m); the Extended Model rows add the bmw_320i wheelbase and steering rate.  Prints medians over
repeats and the ratios measured in the same run.

    .venv/bin/python -m bench.primitives [--repeats N]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from primitives import (
    State,
    VehicleParams,
    basic_stop_states,
    basic_trajectories,
    ctra_stop_states,
    ctra_trajectories,
    extended_stop_states,
    extended_trajectories,
)

DT_CTRA = 0.01112  # [s], the paper's step
SPEEDS = (5.0, 10.0, 20.0)  # [m/s]


def median_seconds(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=21, help="repeats of each closed-form timing")
    parser.add_argument("--ctra-repeats", type=int, default=5, help="repeats of each CTRA timing")
    args = parser.parse_args()

    params = VehicleParams(a_max=10.0, r_turn=12.5, wheelbase=2.5789128, steer_rate_max=0.4)
    b = np.linspace(-1.0, -0.1, 1000)
    rows = []
    for v0 in SPEEDS:
        start = State(0.0, 0.0, 0.0, v0, 0.0)
        rows.append((
            v0,
            median_seconds(lambda start=start: ctra_stop_states(start, params, b, DT_CTRA), args.ctra_repeats),
            median_seconds(lambda start=start: basic_stop_states(start, params, b, 1), args.repeats),
            median_seconds(lambda start=start: extended_stop_states(start, params, b, 1), args.repeats),
            median_seconds(lambda start=start: ctra_trajectories(start, params, b, DT_CTRA), args.ctra_repeats),
            median_seconds(lambda start=start: basic_trajectories(start, params, b, 1, 250), args.repeats),
            median_seconds(lambda start=start: extended_trajectories(start, params, b, 1, 250), args.repeats),
        ))

    print("Table II on this machine: median wall time [ms] of 1000 primitives, ratio = CTRA / closed form")
    print(f"CTRA dt = {DT_CTRA} s; closed form: Basic Model (the paper's) and Extended Model (chords = 1)\n")
    header = (f"{'v0 [m/s]':>8} | {'CTRA':>9} {'Basic':>8} {'Extended':>9} {'ratio B':>8} {'ratio E':>8}"
              f" || {'CTRA':>9} {'Basic':>8} {'Extended':>9} {'ratio B':>8} {'ratio E':>8}")
    print(f"{'':>8} | {'1000 stop states':^46} || {'1000 trajectories x 250 samples':^46}")
    print(header)
    print("-" * len(header))
    for v0, c_stop, b_stop, e_stop, c_traj, b_traj, e_traj in rows:
        print(f"{v0:8.0f} | {c_stop * 1e3:9.2f} {b_stop * 1e3:8.3f} {e_stop * 1e3:9.3f} {c_stop / b_stop:8.0f}"
              f" {c_stop / e_stop:8.0f} || {c_traj * 1e3:9.2f} {b_traj * 1e3:8.3f} {e_traj * 1e3:9.3f}"
              f" {c_traj / b_traj:8.0f} {c_traj / e_traj:8.0f}")
    basic_stop = [row[2] for row in rows]
    print(f"\nclosed-form stop states, v0 = 20 vs 5 m/s: Basic x{basic_stop[2] / basic_stop[0]:.2f}, "
          f"Extended x{rows[2][3] / rows[0][3]:.2f} (flat = independent of v0)")
    print(f"targets: ratio at v0 = 20 m/s >= 50 (Basic: {rows[2][1] / rows[2][2]:.0f}); "
          f"1000 stop states < 2 ms (Basic: {rows[2][2] * 1e3:.3f} ms, Extended: {rows[2][3] * 1e3:.3f} ms)")


if __name__ == "__main__":
    main()
