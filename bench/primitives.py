"""Reproduce the paper's Table II on this machine: closed form against CTRA, compiled and vectorized.

CTRA is timed twice with the same step rule: compiled (numba, one row at a time: the honest baseline, quoted
first) and stepped by numpy calls from Python.  The Extended Model is timed with exact T stretches (the default)
and with the paper's chord linearization (t_rule="chord") in the same run.

1000 stop states (1000 b values evenly over [-1, -0.1], one start, s = +1) and 1000 trajectories of 250 samples,
for v0 = 5, 10 and 20 m/s; CTRA steps at dt = 0.01112 s.  Parameters as in the paper (a_max = 10 m/s^2,
r_turn = 12.5 m); the Extended Model rows add the bmw_320i wheelbase and steering rate.  Prints medians over
repeats and the ratios measured in the same run.

A second table times the Extended Model against its last numpy implementation (BASELINE_COMMIT, loaded from
git into a temporary package) on the v0 = 20 m/s rows and on the tree planner's call pattern: 31 primitives x
70 samples (dt = 0.05 s; the baseline had only the chord rule, now the exact one), one ``extended_states``
call per expansion.

    .venv/bin/python -m bench.primitives [--repeats N]
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from primitives import (
    State,
    VehicleParams,
    basic_stop_states,
    basic_trajectories,
    ctra_stop_states,
    ctra_trajectories,
    extended_states,
    extended_stop_states,
    extended_trajectories,
    is_admissible,
)
from primitives.ctra import ctra_stop_states_compiled

DT_CTRA = 0.01112  # [s], the paper's step
SPEEDS = (5.0, 10.0, 20.0)  # [m/s]
BASELINE_COMMIT = "b52d4e5349051787792c23b6ecbac7ba6ca752a9"  # last numpy-only piece tables
PLANNER_DT = 0.05  # [s]
PLANNER_SAMPLES = 70


def median_seconds(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def load_baseline(directory: str):
    """The ``primitives`` package of BASELINE_COMMIT as ``primitives_baseline``, or None without git."""
    root = Path(__file__).resolve().parents[1]
    try:
        names = subprocess.run(
            ["git", "-C", str(root), "ls-tree", "--name-only", BASELINE_COMMIT, "primitives/"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.split()
        package = Path(directory) / "primitives_baseline"
        package.mkdir()
        for name in names:
            text = subprocess.run(
                ["git", "-C", str(root), "show", f"{BASELINE_COMMIT}:{name}"],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
            (package / Path(name).name).write_text(text)
    except (OSError, subprocess.CalledProcessError) as error:
        print(f"baseline {BASELINE_COMMIT[:10]} unavailable ({error}); no ratios against it")
        return None
    sys.path.insert(0, directory)
    return importlib.import_module("primitives_baseline")


def planner_pattern(params):
    """31 admissible starts (seeded) with the planner's actions, and its sample times (the planner's call)."""
    rng = np.random.default_rng(1)
    n = 44
    starts = np.column_stack(
        [
            rng.uniform(-5, 5, n),
            rng.uniform(-5, 5, n),
            rng.uniform(-1, 1, n),
            rng.uniform(10, 30, n),
            rng.uniform(-0.05, 0.05, n),
        ]
    )
    b = rng.choice([-1.0, -0.95, -0.8, -0.6], n)
    s = rng.choice([-1.0, 1.0], n)
    ok = is_admissible(starts, params, b, s)
    return starts[ok], b[ok], s[ok], np.arange(PLANNER_SAMPLES) * PLANNER_DT


def baseline_table(args, params, b) -> None:
    with tempfile.TemporaryDirectory() as directory:
        old = load_baseline(directory)
        if old is None:
            return
        old_params = old.VehicleParams(
            a_max=params.a_max, r_turn=params.r_turn, wheelbase=params.wheelbase, steer_rate_max=params.steer_rate_max
        )
        start = State(0.0, 0.0, 0.0, 20.0, 0.0)
        old_start = old.State(0.0, 0.0, 0.0, 20.0, 0.0)
        bmw = VehicleParams.preset("bmw_320i")
        old_bmw = old.VehicleParams.preset("bmw_320i")
        starts, pb, ps, t = planner_pattern(bmw)
        cases = (
            (
                "1000 stop states, v0 = 20 m/s",
                lambda: old.extended_stop_states(old_start, old_params, b, 1),
                lambda: extended_stop_states(start, params, b, 1),
            ),
            (
                "1000 trajectories x 250, v0 = 20",
                lambda: old.extended_trajectories(old_start, old_params, b, 1, 250),
                lambda: extended_trajectories(start, params, b, 1, 250),
            ),
            (
                f"planner: {len(pb)} x {t.size} samples, dt {PLANNER_DT}",
                lambda: old.extended_states(starts, old_bmw, pb, ps, t, chords=1),
                lambda: extended_states(starts, bmw, pb, ps, t),
            ),
        )
        print(
            f"\nExtended Model against the numpy baseline (git {BASELINE_COMMIT[:10]}): median [ms], ratio = "
            f"baseline / now"
        )
        header = f"{'':<36} {'baseline':>9} {'now':>9} {'ratio':>7}"
        print(header)
        print("-" * len(header))
        for name, before, after in cases:
            repeats = args.repeats * (10 if "planner" in name else 1)
            t_before, t_after = median_seconds(before, repeats), median_seconds(after, repeats)
            print(f"{name:<36} {t_before * 1e3:9.3f} {t_after * 1e3:9.3f} {t_before / t_after:7.1f}")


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
        rows.append(
            (
                v0,
                median_seconds(lambda start=start: ctra_stop_states_compiled(start, params, b, DT_CTRA), args.repeats),
                median_seconds(lambda start=start: ctra_stop_states(start, params, b, DT_CTRA), args.ctra_repeats),
                median_seconds(lambda start=start: basic_stop_states(start, params, b, 1), args.repeats),
                median_seconds(lambda start=start: extended_stop_states(start, params, b, 1), args.repeats),
                median_seconds(
                    lambda start=start: extended_stop_states(start, params, b, 1, chords=1, t_rule="chord"),
                    args.repeats,
                ),
                median_seconds(lambda start=start: ctra_trajectories(start, params, b, DT_CTRA), args.ctra_repeats),
                median_seconds(lambda start=start: basic_trajectories(start, params, b, 1, 250), args.repeats),
                median_seconds(lambda start=start: extended_trajectories(start, params, b, 1, 250), args.repeats),
            )
        )

    print("Table II on this machine: median wall time [ms] of 1000 primitives, ratio = CTRA / closed form")
    print(
        f"CTRA dt = {DT_CTRA} s, compiled (numba) and numpy-vectorized; closed form: Basic Model (the paper's), "
        "Extended Model with exact T stretches (the default) and with the paper's chords (t_rule='chord')\n"
    )
    header = (
        f"{'v0 [m/s]':>8} | {'CTRA jit':>9} {'CTRA np':>9} {'Basic':>8} {'Ext.':>8} {'Ext.chord':>9}"
        f" {'jit/B':>7} {'jit/E':>7} {'np/B':>7} {'np/E':>7} {'E/chord':>7}"
    )
    print(f"{'':>8} | {'1000 stop states':^95}")
    print(header)
    print("-" * len(header))
    for v0, c_jit, c_np, b_stop, e_stop, e_chord, *_ in rows:
        print(
            f"{v0:8.0f} | {c_jit * 1e3:9.3f} {c_np * 1e3:9.2f} {b_stop * 1e3:8.3f} {e_stop * 1e3:8.3f}"
            f" {e_chord * 1e3:9.3f} {c_jit / b_stop:7.1f} {c_jit / e_stop:7.1f} {c_np / b_stop:7.0f}"
            f" {c_np / e_stop:7.0f} {e_stop / e_chord:7.2f}"
        )
    header = f"{'v0 [m/s]':>8} | {'CTRA np':>9} {'Basic':>8} {'Ext.':>8} {'np/B':>7} {'np/E':>7}"
    print(f"\n{'':>8} | {'1000 trajectories x 250 samples':^45}")
    print(header)
    print("-" * len(header))
    for v0, *_, c_traj, b_traj, e_traj in rows:
        print(
            f"{v0:8.0f} | {c_traj * 1e3:9.2f} {b_traj * 1e3:8.3f} {e_traj * 1e3:8.3f} {c_traj / b_traj:7.0f}"
            f" {c_traj / e_traj:7.0f}"
        )
    fast = rows[2]
    print(
        f"\nclosed-form stop states, v0 = 20 vs 5 m/s: Basic x{fast[3] / rows[0][3]:.2f}, "
        f"Extended x{fast[4] / rows[0][4]:.2f} (flat = independent of v0)"
    )
    print(
        f"targets at v0 = 20 m/s: compiled CTRA / Extended (exact) >= 20: {fast[1] / fast[4]:.1f}; "
        f"Extended exact / chord <= 1.5: {fast[4] / fast[5]:.2f}; "
        f"1000 stop states < 2 ms (Basic: {fast[3] * 1e3:.3f} ms, Extended: {fast[4] * 1e3:.3f} ms)"
    )
    baseline_table(args, params, b)


if __name__ == "__main__":
    main()
