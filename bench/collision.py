"""Benchmark of planner.collision: time per 1000 candidate trajectories of 30 samples (a script, not a test).

    .venv/bin/python -m bench.collision [--repeats 15] [--dc-python /tmp/cr_dc_venv/bin/python] [--baseline REV]

Scenes: 50 moving cars on a 4-lane highway (seeded), and the largest CommonRoad scenario of data/commonroad
USA_US101-23_1_T-1 (57 obstacles) through ``scenarios.load_scenario``.  Trajectories: 1000 seeded
constant-acceleration / constant-yaw-rate fans from the ego start, 30 samples at 0.1 s.

When a Python with ``commonroad-drivability-checker`` is given (a scratch venv; never a project dependency), the
same trajectories and obstacles (as per-step oriented boxes) go through its
``trajectories_collision_dynamic_obstacles`` with the OBB-sum preprocessing of its continuous check, and the
ratio is printed.  All figures are medians over ``--repeats`` runs.

Planner pattern: one call per tree node as ``planner.tree`` makes it: the 11 to-stop completions from the start
of a library scenario (with its road, followers excluded) at dt = 0.05 s, ``clearance_horizon=1.0``, in ms per
call: narrow-street-parked-cars (11 x 53 samples) and highway-debris-swerve cut to 11 x 150 samples.

``--baseline REV`` (default 1af3c65, the numpy checker before the numba kernels; fa76089 is the one before the
pre-filter proofs and index-pair broad phase, 4a44ddc the one before the first speed-up) times the same rows
with ``planner/collision.py`` of that git revision, loaded from ``git show`` into a scratch module, side by side
("before" / "after"); ``--baseline ''`` skips it.  (Later revisions import the kernels of the working tree's
``planner._collision_kernels``: compare those only while the kernel module is unchanged; from the split of the
checker into ``planner/collision_*.py`` on, a revision's ``collision.py`` imports the working tree's other
modules, so only the orchestration is compared.)

The kernels are compiled once per machine (numba cache); the first call of a fresh process pays the cache load
and numba's start-up (a few tenths of a second), which the warm-up call of each row absorbs.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

import planner.collision
from planner.collision import CollisionWorld
from scenarios import follower_ids
from scenarios.model import Obstacle, ObstacleState, Rectangle

LIBRARY = Path(__file__).resolve().parents[1] / "scenarios/library"
PLANNER_ROWS = (("narrow-street-parked-cars", None), ("highway-debris-swerve", 150))  # (scenario, samples)

US101 = Path(__file__).resolve().parents[1] / "data" / "commonroad" / "USA_US101-23_1_T-1.xml"
EGO_SIZE = (4.508, 1.61)  # [m], bmw_320i
DT, SAMPLES, TRAJECTORIES = 0.1, 30, 1000

DC_SCRIPT = r"""
import json, sys, time
import numpy as np
import commonroad_dc.pycrcc as pycrcc
from commonroad_dc.collision.trajectory_queries import trajectory_queries

data = np.load(sys.argv[1])
repeats = int(sys.argv[2])
def tvo(poses, present, half_l, half_w):
    # A time-variant object from the first present step on (steps after it vanishes are dropped).
    steps = np.flatnonzero(present)
    obj = pycrcc.TimeVariantCollisionObject(int(steps[0]) if len(steps) else 0)
    for i in steps:
        x, y, psi = poses[i]
        obj.append_obstacle(pycrcc.RectOBB(half_l, half_w, psi, x, y))
    return obj
def build():
    ego = [tvo(p, np.ones(len(p), bool), data["ego_half"][0], data["ego_half"][1]) for p in data["ego"]]
    obstacles = [tvo(p, pr, h[0], h[1]) for p, pr, h in zip(data["obs"], data["present"], data["obs_half"])
                 if pr.any()]
    # The continuous check: each trajectory's consecutive boxes merged into one OBB per step (OBB sum).
    def obb_sum(o):
        merged = trajectory_queries.trajectory_preprocess_obb_sum(o)
        return merged[0] if isinstance(merged, list) else merged  # this build returns a one-element list
    ego = [obb_sum(e) for e in ego]
    obstacles = [obb_sum(o) if o.time_end_idx() > o.time_start_idx() else o for o in obstacles]
    return ego, obstacles
method = "grid"
for candidate in ("box2d", "fcl", "grid"):  # the first broadphase this build accepts
    try:
        trajectory_queries.trajectories_collision_dynamic_obstacles(*build(), method=candidate)
        method = candidate
        break
    except TypeError:
        continue
times_query, times_total = [], []
for _ in range(repeats):
    t0 = time.perf_counter()
    ego, obstacles = build()
    t1 = time.perf_counter()
    result = trajectory_queries.trajectories_collision_dynamic_obstacles(ego, obstacles, method=method)
    t2 = time.perf_counter()
    times_query.append(t2 - t1)
    times_total.append(t2 - t0)
print(json.dumps({"query": float(np.median(times_query)), "total": float(np.median(times_total)), "method": method,
                  "colliding": int(sum(1 for r in list(result)[:len(data["ego"])] if r != -1))}))
"""


def fan_trajectories(x0: float, y0: float, psi0: float, v0: float, rng: np.random.Generator) -> np.ndarray:
    """(TRAJECTORIES, SAMPLES, 3) CTRA-like fans: random acceleration and yaw rate, speed kept >= 0."""
    t = np.arange(SAMPLES) * DT
    accel = rng.uniform(-9.0, 1.0, TRAJECTORIES)[:, None]
    yaw_rate = rng.uniform(-0.4, 0.4, TRAJECTORIES)[:, None]
    speed = np.maximum(v0 + accel * t, 0.0)
    psi = psi0 + yaw_rate * t
    step = speed * DT
    x = x0 + np.concatenate([np.zeros((TRAJECTORIES, 1)), np.cumsum(step[:, :-1] * np.cos(psi[:, :-1]), 1)], 1)
    y = y0 + np.concatenate([np.zeros((TRAJECTORIES, 1)), np.cumsum(step[:, :-1] * np.sin(psi[:, :-1]), 1)], 1)
    return np.stack([x, y, psi], axis=-1)


def highway_obstacles(rng: np.random.Generator) -> list[Obstacle]:
    """50 cars in 4 lanes around the ego, 20-30 m/s, some changing lanes; states every 0.1 s for 4 s."""
    obstacles = []
    times = np.arange(41) * 0.1
    for n in range(50):
        lane = rng.integers(0, 4)
        x0 = rng.uniform(-60.0, 200.0)
        if abs(x0) < 8.0 and lane == 1:
            x0 += 20.0  # keep the ego's own spot free
        speed = rng.uniform(18.0, 30.0)
        lateral = (lane - 1) * 3.5 + (rng.uniform(-3.5, 3.5) * np.clip(times - 1.0, 0, 2) / 2 if n % 5 == 0 else 0)
        psi = np.gradient(np.broadcast_to(lateral, times.shape), speed * 0.1)
        states = tuple(
            ObstacleState(float(t), float(x0 + speed * t), float(yy), float(np.arctan(p)))
            for t, yy, p in zip(times, np.broadcast_to(lateral, times.shape), psi, strict=True)
        )
        obstacles.append(Obstacle(f"car{n}", Rectangle(4.5, 1.8), states))
    return obstacles


def time_ours(
    world: Any, t: np.ndarray, poses: np.ndarray, repeats: int, module: Any = planner.collision, **options
) -> tuple:
    module.check_trajectories(world, t, poses, **options)  # warm the per-grid cache (built once per time grid)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        report = module.check_trajectories(world, t, poses, **options)
        times.append(time.perf_counter() - start)
    return float(np.median(times)), report


def baseline_module(revision: str) -> Any:
    """``planner/collision.py`` of a git revision as a scratch module (None when unavailable)."""
    if not revision:
        return None
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run(
        ["git", "show", f"{revision}:planner/collision.py"], cwd=root, capture_output=True, text=True, check=False
    )
    if out.returncode != 0:
        print(f"no baseline: git show {revision} failed: {out.stderr.strip()}", file=sys.stderr)
        return None
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as handle:
        handle.write(out.stdout)
    # In the planner package, so that a revision with kernels imports them (those of the working tree).
    spec = importlib.util.spec_from_file_location(f"planner.collision_{revision}", handle.name)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    os.unlink(handle.name)
    return module


def planner_pattern(name: str, samples: int | None) -> tuple[Any, np.ndarray, np.ndarray]:
    """The scenario and the (11, T, 3) to-stop completions the tree planner checks at its root node."""
    from planner.options import PlanOptions
    from planner.tree import TreePlanner
    from primitives import extended_states, is_admissible
    from scenarios import load_scenario

    scenario = load_scenario(LIBRARY / f"{name}.json")
    options = PlanOptions()
    tree = TreePlanner(scenario, options)
    state = scenario.initial_state.as_array()
    action_b = getattr(tree, "action_b", None)
    action_s = getattr(tree, "action_s", None)
    if action_b is None:  # older planner.tree
        action_b, action_s = tree._b, tree._s
    ok = is_admissible(state, scenario.vehicle, action_b, action_s)
    b, s = action_b[ok], action_s[ok]
    t_stop = -state[3] / (b * scenario.vehicle.a_max)
    n_samples = int(math.ceil(t_stop.max() / options.dt - 1e-9)) + 1
    times = np.arange(n_samples) * options.dt
    completion = extended_states(
        state, scenario.vehicle, b, s, times, chords=options.actions.chords, t_rule=options.actions.t_rule
    )
    poses = completion[:, :samples, :3]
    return scenario, times[:samples], poses


def time_drivability_checker(
    dc_python: str, world: CollisionWorld, t: np.ndarray, poses: np.ndarray, repeats: int
) -> dict | None:
    """Run the CommonRoad drivability checker on the same trajectories and obstacles in its own venv."""
    if not dc_python or not os.path.exists(dc_python):
        return None
    grid = world.time_grid(t)
    present = np.zeros((len(world.obstacles), len(t)), dtype=bool)
    halves = []
    for j, obstacle in enumerate(world.obstacles):
        _, present[j] = obstacle.poses_at(t)
        shape = obstacle.shape
        halves.append((shape.length / 2, shape.width / 2) if hasattr(shape, "length") else (shape.radius,) * 2)
    with tempfile.TemporaryDirectory() as folder:
        data, script = Path(folder) / "case.npz", Path(folder) / "dc.py"
        np.savez(
            data, ego=poses, obs=grid.poses, present=present, obs_half=np.array(halves), ego_half=np.array(EGO_SIZE) / 2
        )
        script.write_text(DC_SCRIPT)
        out = subprocess.run(
            [dc_python, str(script), str(data), str(repeats)], capture_output=True, text=True, check=False
        )
    if out.returncode != 0:
        # nanobind prints leak warnings at exit; show the first real error line.
        lines = [x for x in out.stderr.splitlines() if "leaked" not in x and "nanobind" not in x]
        print(f"drivability checker failed: {lines[-1:]}", file=sys.stderr)
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--dc-python", default="/tmp/cr_dc_venv/bin/python")
    parser.add_argument("--baseline", default="1af3c65", help="git revision to compare with ('' for none)")
    args = parser.parse_args()
    rng = np.random.default_rng(7)
    t = np.arange(SAMPLES) * DT
    scenes = [
        (
            "highway, 50 moving cars",
            CollisionWorld(highway_obstacles(rng), vehicle_size=EGO_SIZE),
            fan_trajectories(0.0, 0.0, 0.0, 25.0, rng),
        )
    ]
    try:
        from scenarios import load_scenario

        scenario = load_scenario(US101)
        world = CollisionWorld.from_scenario(scenario)  # all 57 obstacles (followers counted, like the DC)
        s = scenario.initial_state
        scenes.append(
            (f"{US101.stem} ({len(world.obstacles)} obstacles)", world, fan_trajectories(s.x, s.y, s.psi, s.v, rng))
        )
    except Exception as error:  # noqa: BLE001  (the loader may be missing: skip the row, say why)
        print(f"skipping {US101.name}: {type(error).__name__}: {error}")

    before = baseline_module(args.baseline)
    modules = [("after", planner.collision)] + ([("before", before)] if before is not None else [])

    header = (
        f"{'scene':44} {'code':>6} {'ours ms':>8} {'ours+clr':>9} {'ours+road':>9} {'DC query':>9}"
        f" {'DC total':>9} {'ratio':>6} {'hits':>5} {'DC hits':>7}"
    )
    print(f"per {TRAJECTORIES} trajectories x {SAMPLES} samples, median of {args.repeats} runs")
    print(header)
    for name, world, poses in scenes:
        dc = time_drivability_checker(
            args.dc_python, CollisionWorld(world.obstacles, vehicle_size=EGO_SIZE), t, poses, args.repeats
        )
        dc_query = dc["query"] if dc else float("nan")
        dc_total = dc["total"] if dc else float("nan")
        for code, module in modules:
            road_world = module.CollisionWorld(world.obstacles, world.road_geometry, vehicle_size=EGO_SIZE)
            plain_world = module.CollisionWorld(world.obstacles, vehicle_size=EGO_SIZE)  # the same, no road
            collision_only, report = time_ours(plain_world, t, poses, args.repeats, module, clearance_horizon=0.0)
            with_clearance, _ = time_ours(plain_world, t, poses, args.repeats, module, clearance_horizon=2.0)
            with_road, _ = (
                time_ours(road_world, t, poses, args.repeats, module, clearance_horizon=0.0)
                if world.road_geometry is not None
                else (float("nan"), None)
            )
            ratio = collision_only / dc_query if dc else float("nan")
            print(
                f"{name:44} {code:>6} {1e3 * collision_only:8.2f} {1e3 * with_clearance:9.2f}"
                f" {1e3 * with_road:9.2f} {1e3 * dc_query:9.2f} {1e3 * dc_total:9.2f} {ratio:6.2f}"
                f" {int(report.collides.sum()):5d} {dc['colliding'] if dc else '-':>7}"
            )
    print("ours ms: collision only (clearance_horizon=0); ours+clr: with clearance up to 2 m; ours+road: plus the")
    print("drivable area; DC query: drivability checker collision query only; DC total: plus building its objects")
    print("and the OBB-sum preprocessing; ratio = ours ms / DC query.")
    print()
    print(
        f"planner pattern: one call per tree node, road, clearance_horizon=1.0, ms per call, median of"
        f" {args.repeats} runs"
    )
    print(f"{'scenario':30} {'K x T':>9} {'code':>6} {'ms/call':>8} {'horizon 0':>9} {'hits':>5} {'off road':>8}")
    for name, samples in PLANNER_ROWS:
        scenario, times, poses = planner_pattern(name, samples)
        for code, module in modules:
            world = module.CollisionWorld.from_scenario(scenario, exclude_ids=follower_ids(scenario))
            per_call, report = time_ours(world, times, poses, max(args.repeats, 30), module, clearance_horizon=1.0)
            plain, _ = time_ours(world, times, poses, max(args.repeats, 30), module, clearance_horizon=0.0)
            shape = f"{poses.shape[0]} x {poses.shape[1]}"
            print(
                f"{name:30} {shape:>9} {code:>6} {1e3 * per_call:8.2f} {1e3 * plain:9.2f}"
                f" {int(report.collides.sum()):5d} {int(report.off_road.sum()):8d}"
            )


if __name__ == "__main__":
    main()
