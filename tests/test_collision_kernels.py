"""The numba kernels of planner.collision: the broad phase against an all-pairs run of the same kernel, the
near-contact buffers, and edge cases (empty batches, single samples, absent obstacles, t_offset, road only)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

import planner.collision as collision
from planner import _collision_kernels as kernels
from planner.collision import CONTACT_TOLERANCE, CollisionWorld, check_trajectories, footprint_corners
from planner.collision_grids import CHUNK
from scenarios.model import Circle, Obstacle, ObstacleState, Polygon, Rectangle, Road

SIZE = (4.5, 1.8)
T = np.arange(21) * 0.1  # [s]


def random_scene(seed: int) -> tuple[CollisionWorld, np.ndarray]:
    """A seeded mix of static and moving rectangles, discs and polygons on a road with a hole, and 40 curving
    trajectories through it."""
    rng = np.random.default_rng(seed)
    obstacles = []
    for n in range(12):
        shape = [Rectangle(4.0, 1.8), Circle(0.6), Polygon(((0, 0), (2, 0), (2, 1), (1, 2), (0, 1)))][n % 3]
        x, y = rng.uniform(0.0, 40.0), rng.uniform(-6.0, 6.0)
        if n % 2:  # moving, with a kink inside an interval and a late appearance for some
            start = 0.55 if n % 4 == 1 else -1.0
            states = (
                ObstacleState(start, x, y, rng.uniform(-3, 3)),
                ObstacleState(1.03, x - 5.0, y + rng.uniform(-2, 2), rng.uniform(-3, 3)),
                ObstacleState(3.0, x - 12.0, y, rng.uniform(-3, 3)),
            )
        else:
            states = (ObstacleState(0.0, x, y, rng.uniform(-3, 3)),)
        obstacles.append(Obstacle(f"o{n}", shape, states))
    road = Road(([[(-10, -9), (60, -9), (60, 9), (-10, 9)], [(25, -1), (28, -1), (28, 1), (25, 1)]],))
    k = 40
    speed = rng.uniform(0.0, 20.0, (k, 1))
    yaw_rate = rng.uniform(-1.5, 1.5, (k, 1))
    psi = rng.uniform(-0.3, 0.3, (k, 1)) + yaw_rate * T
    x = np.cumsum(np.concatenate([np.zeros((k, 1)), speed * 0.1 * np.cos(psi[:, :-1])], axis=1), axis=1)
    y = rng.uniform(-5.0, 5.0, (k, 1)) + np.cumsum(
        np.concatenate([np.zeros((k, 1)), speed * 0.1 * np.sin(psi[:, :-1])], axis=1), axis=1
    )
    return CollisionWorld(obstacles, road.geometry, vehicle_size=SIZE), np.stack([x, y, psi], axis=-1)


def kernel_outputs(world: CollisionWorld, poses: np.ndarray, horizon: float, all_pairs: bool) -> tuple:
    """check_batch on the world's grid arrays; with ``all_pairs`` every (trajectory, interval, part) is a
    candidate within contact reach (boxes covering the plane), so the broad phase drops nothing."""
    checker = collision._Checker(world, T, T, poses, *SIZE, frozenset(), horizon, 0.0)
    obs_tables, obs_kink_tables = checker._obstacle_tables()
    boxes, chunk_boxes, chunk_phase = checker._part_boxes()
    if all_pairs:
        # Only where the obstacle is present (absent obstacles stay empty, as the model requires).
        present = np.isfinite(boxes[..., 0])
        boxes = np.where(present[..., None], [-np.inf, -np.inf, np.inf, np.inf], boxes)
        chunk_boxes = np.broadcast_to([-np.inf, -np.inf, np.inf, np.inf], chunk_boxes.shape).copy()
    start_inside = shapely.contains_xy(world.road_geometry, poses[:, 0, 0], poses[:, 0, 1])
    return kernels.check_batch(
        poses,
        *SIZE,
        CONTACT_TOLERANCE,
        horizon,
        start_inside,
        obs_tables,
        obs_kink_tables,
        world.part_int,
        world.part_float,
        world.part_vertices_padded,
        world.part_normals,
        boxes,
        chunk_boxes,
        chunk_phase,
        CHUNK,
        10_000,
    )


def reference_distance(world: CollisionWorld, poses: np.ndarray, k: int, i: int, part: int) -> float:
    """Smallest shapely distance of the ego footprint (chord and linear heading, a motion the model covers) and
    the part's obstacle (its polygon: circumscribes discs) at 21 times in interval i."""
    obstacle = world.obstacles[world.part_obstacle[part]]
    dpsi = np.angle(np.exp(1j * (poses[k, i + 1, 2] - poses[k, i, 2])))
    best = np.inf
    for s in np.linspace(0.0, 1.0, 21):
        pose = (1 - s) * poses[k, i] + s * poses[k, i + 1]
        pose[2] = poses[k, i, 2] + s * dpsi
        time = (1 - s) * T[i] + s * T[i + 1]
        first, last = obstacle.present_interval
        if first <= time <= last:
            ego = shapely.Polygon(footprint_corners(pose, *SIZE))
            best = min(best, ego.distance(obstacle.world_polygon_at(time)))
    return best


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("horizon", [0.0, 1.5])
def test_the_broad_phase_drops_only_separated_pairs(seed: int, horizon: float) -> None:
    """The hierarchical AABB broad phase (trajectory, chunk and interval boxes) against all pairs: every proven
    overlap and near contact it drops is a pair farther apart than the contact tolerance (the relative sweep's
    hull is larger than the true sweep, so a pair the boxes separate may still fail the SAT); the road pairs,
    and otherwise the clearance, which is never lower (the AABB separation is one more lower bound)."""
    world, poses = random_scene(seed)
    fast = kernel_outputs(world, poses, horizon, all_pairs=False)
    brute = kernel_outputs(world, poses, horizon, all_pairs=True)
    (sat_hit, owner, sat_off, running), (brute_hit, brute_owner, brute_off, brute_running) = fast[:4], brute[:4]
    n_intervals = len(T) - 1
    assert 0 < (sat_hit < n_intervals).sum() < len(poses) and 0 < (sat_off < n_intervals).sum() < len(poses)
    assert np.array_equal(sat_off, brute_off)  # road segments are static: their boxes are exact
    assert np.all(sat_hit >= brute_hit)
    dropped = []
    for k in np.flatnonzero(sat_hit > brute_hit):
        dropped.append((k, brute_hit[k], brute_owner[k]))
    same = sat_hit == brute_hit
    assert np.array_equal(owner[same], brute_owner[same])
    limit = np.minimum(sat_hit, brute_hit)
    near = {tuple(row) for row in fast[5][: fast[7]] if row[1] < limit[row[0]]}
    brute_near = {tuple(row) for row in brute[5][: brute[7]] if row[1] < limit[row[0]]}
    assert near <= brute_near
    dropped += sorted(brute_near - near)
    for k, i, part in dropped:
        assert reference_distance(world, poses, k, i, part) > CONTACT_TOLERANCE, (k, i, part)
    assert {tuple(r) for r in fast[8][: fast[10]]} == {tuple(r) for r in brute[8][: brute[10]]}
    rows = np.flatnonzero(same)
    last = np.minimum(sat_hit[rows], n_intervals - 1)
    clearance = np.minimum(running[rows, last, 0], horizon)
    assert np.all(clearance >= np.minimum(brute_running[rows, last, 0], horizon) - 1e-12)
    if horizon:
        assert np.any(clearance < horizon)


def test_near_contacts_beyond_the_buffer_capacity_run_again(monkeypatch) -> None:
    """Grazing sweeps (0 < SAT gap <= threshold: FCL decides) beyond the kernel's buffer give the same report."""
    wall = Obstacle("wall", Rectangle(40.0, 1.0), (ObstacleState(0.0, 20.0, 0.9 + 0.5 + 2e-6, 0.0),))
    edge = Road(([[(-10, -5), (100, -5), (100, 0.9 + 3e-6), (-10, 0.9 + 3e-6)]],))
    world = CollisionWorld([wall], edge.geometry, vehicle_size=SIZE)
    poses = np.stack(
        [
            np.column_stack([np.full(len(T), 2.0 * k), np.zeros(len(T)), np.zeros(len(T))])
            + [[10.0, 0.0, 0.0]] * np.arange(len(T))[:, None] * [1, 0, 0]
            for k in range(5)
        ]
    )
    normal = check_trajectories(world, T, poses)
    monkeypatch.setattr(collision, "_NEAR_CAPACITY", -4 * len(poses))  # no room at all: the kernel runs twice
    rerun = check_trajectories(world, T, poses)
    assert normal.collides.all() and normal.off_road.all()  # 2e-6 and 3e-6 m: within CONTACT_TOLERANCE
    assert normal.obstacle_ids == rerun.obstacle_ids == ["wall"] * 5
    np.testing.assert_array_equal(normal.first_collision_time, rerun.first_collision_time)
    np.testing.assert_array_equal(normal.first_off_road_time, rerun.first_off_road_time)
    np.testing.assert_array_equal(normal.min_clearance, rerun.min_clearance)


def test_empty_batches_and_worlds() -> None:
    world, poses = random_scene(0)
    empty = check_trajectories(world, T, poses[:0], clearance_horizon=1.0)
    assert empty.collides.shape == empty.min_clearance.shape == empty.off_road.shape == (0,)
    nothing = CollisionWorld([], vehicle_size=SIZE)  # no parts at all
    report = check_trajectories(nothing, T, poses, clearance_horizon=1.5)
    assert not report.collides.any() and not report.off_road.any() and report.obstacle_ids == [None] * len(poses)
    assert np.all(report.min_clearance == 1.5)
    # Margins and bounds of the ego alone: its own corner acceleration bound / 8 per interval.
    assert np.all(report.margin >= 0.0) and np.all(report.false_alarm_bound >= CONTACT_TOLERANCE)
    turning = np.abs(np.diff(poses[..., 2], axis=1)).max(axis=1) > 1e-3
    assert np.all(report.margin[turning] > 0.0)


def test_road_only_world() -> None:
    road = Road(([[(-10, -5), (100, -5), (100, 5), (-10, 5)]],))
    world = CollisionWorld([], road.geometry, vehicle_size=SIZE)
    t = np.arange(11) * 0.5
    inside = np.column_stack([t * 5.0, np.zeros(11), np.zeros(11)])
    leaving = np.column_stack([t * 5.0, t * 1.0, np.full(11, np.arctan2(1.0, 5.0))])  # the side reaches y = 5
    outside = inside + [0.0, 20.0, 0.0]
    report = check_trajectories(world, t, np.stack([inside, leaving, outside]), t_offset=2.0)
    assert report.off_road.tolist() == [False, True, True] and not report.collides.any()
    # The left rear corner of the leaving ego touches y = 5 between t = 3.5 and 4 s (+ the offset).
    assert report.first_off_road_time[1] == pytest.approx(2.0 + 3.5)
    assert report.first_off_road_time[2] == 2.0  # starts outside: t[0], absolute
    corners = footprint_corners(leaving, *SIZE)
    assert corners[7, :, 1].max() < 5.0 < corners[8, :, 1].max()


def test_single_samples_absent_obstacles_and_offsets() -> None:
    """An obstacle present from t = 1 s to 2 s: a single-sample check finds it at absolute times in it and not
    after it vanishes.  (Before it appears, a single-sample check still counts it when it appears within the
    next 1 s: the zero-length interval takes its presence from the grid [t_offset, t_offset + 1 s].)"""
    box = Obstacle("box", Rectangle(1.0, 1.0), (ObstacleState(1.0, 0.0, 0.0, 0.0), ObstacleState(2.0, 0.0, 0.0, 0.0)))
    world = CollisionWorld([box], vehicle_size=SIZE)
    at = np.zeros((1, 1, 3))
    for offset, expected in ((1.0, True), (1.5, True), (2.0, True), (2.01, False), (3.5, False)):
        report = check_trajectories(world, np.zeros(1), at, t_offset=offset, clearance_horizon=1.0)
        assert report.collides[0] == expected, offset
        if expected:
            assert report.first_collision_time[0] == offset and report.obstacle_ids == ["box"]
            assert report.min_clearance[0] <= 0.0
        else:
            assert report.min_clearance[0] == 1.0  # absent obstacles are not measured
    # Standing still over [0, 3] s: an interval counts when the obstacle is present at any time in it.
    t = np.array([0.0, 0.9, 2.05, 3.0])
    report = check_trajectories(world, t, np.zeros((1, 4, 3)))
    assert report.first_collision_time[0] == 0.9
    report = check_trajectories(world, t[:2], np.zeros((1, 2, 3)), t_offset=0.05)
    assert not report.collides[0]  # [0.05, 0.95] s: before it appears
    report = check_trajectories(world, t[:2], np.zeros((1, 2, 3)), t_offset=0.2)
    assert report.collides[0] and report.first_collision_time[0] == 0.2  # [0.2, 1.1] s: it appears inside
