"""Seeded random scenarios for evaluation sets.

Every scenario is a stretch of road (straight, or a constant-radius curve to the left or right) with 1-3 lanes
of :data:`LANE_WIDTH` = 3.5 m (road width = lanes x 3.5 m, no shoulder), the ego at arc length s = 0 in one of
the lanes, driving along it at a speed drawn from ``speed_range`` (on a curve with the matching yaw rate), and
obstacles placed ahead of the ego:

- static: parked cars (rectangles) at a lane's centre or its edge, pedestrians standing on the road (circles),
  debris (small world-fixed convex polygons);
- moving (a ``moving_fraction`` of them): cars driving along a lane in the ego's direction (slower than the
  ego) or, with two or more lanes, against it in another lane than the ego's, and pedestrians crossing the
  road.

Randomness: scenario ``i`` of seed ``seed`` draws from ``numpy.random.default_rng(SeedSequence(seed,
spawn_key=(i,)))``, so the output depends only on (seed, i, options): the same seed gives identical
scenarios, and the first k scenarios of ``count = n`` equal those of ``count = k``.

Guarantees: no obstacle overlaps the ego footprint (grown by :data:`EGO_CLEARANCE`) at t = 0; the start is
admissible for the planner: ``|yaw_rate| * v <= 2.5 m/s^2`` and ``|yaw_rate| / v <= 0.1 1/m`` (curve radius
chosen accordingly).
"""

from __future__ import annotations

import math

import numpy as np
import shapely

from primitives import State, VehicleParams

from .errors import InvalidValueError
from .model import Circle, Obstacle, ObstacleState, Polygon, Rectangle, Road, Scenario

LANE_WIDTH = 3.5  # [m]
ROAD_BEHIND = 20.0  # [m], road length behind the ego's start
EGO_CLEARANCE = 1.0  # [m], no obstacle comes closer than this to the ego footprint at t = 0
STATE_STEP = 0.5  # [s], time between the states of a moving obstacle
MAX_LATERAL_ACCELERATION = 2.5  # [m/s^2], bound on |yaw_rate| * v of a start on a curve
MAX_START_CURVATURE = 0.1  # [1/m], bound on |yaw_rate| / v of a start on a curve
CAR_SIZE = (4.5, 1.8)  # [m], length x width of generated cars
PEDESTRIAN_RADIUS = 0.35  # [m]
_PLACEMENT_ATTEMPTS = 20


class _Centreline:
    """Arc-length parametrized centreline of a straight road (curvature 0) or a circular curve."""

    def __init__(self, curvature: float) -> None:
        self.curvature = curvature  # [1/m], positive = curving left

    def pose(self, s: np.ndarray, lateral: np.ndarray) -> np.ndarray:
        """``(N, 3)`` x, y, heading at arc length ``s`` [m], offset ``lateral`` [m] to the left."""
        s, lateral = np.broadcast_arrays(np.asarray(s, float), np.asarray(lateral, float))
        k = self.curvature
        heading = k * s
        if k == 0.0:
            x, y = s, np.zeros_like(s)
        else:
            x, y = np.sin(heading) / k, (1.0 - np.cos(heading)) / k
        return np.column_stack([x - lateral * np.sin(heading), y + lateral * np.cos(heading), heading])


def generate_scenarios(
    seed: int,
    count: int,
    *,
    density: float = 3.0,
    speed_range: tuple[float, float] = (5.0, 30.0),
    moving_fraction: float = 0.5,
    curve_fraction: float = 0.5,
    max_lanes: int = 3,
    vehicle: str = "bmw_320i",
) -> list[Scenario]:
    """Generate ``count`` random scenarios.

    Parameters
    ----------
    seed : int, >= 0
    count : int, >= 1
    density : float, [obstacles per 100 m of road ahead], >= 0
        Mean of the Poisson-distributed obstacle count.
    speed_range : (float, float), [m/s]
        Uniform range of the ego's start speed, 0 < min <= max <= 70.
    moving_fraction : float, in [0, 1]
        Probability that an obstacle moves.
    curve_fraction : float, in [0, 1]
        Probability that the road is a curve rather than straight.
    max_lanes : int, 1..5
        Lane count is uniform in 1..max_lanes.
    vehicle : str
        Ego vehicle preset.
    """
    _check_options(seed, count, density, speed_range, moving_fraction, curve_fraction, max_lanes)
    params = VehicleParams.preset(vehicle)
    return [
        _one_scenario(seed, index, params, vehicle, density, speed_range, moving_fraction, curve_fraction, max_lanes)
        for index in range(count)
    ]


def _check_options(seed, count, density, speed_range, moving_fraction, curve_fraction, max_lanes) -> None:
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise InvalidValueError(f"seed must be an integer >= 0, got {seed!r}", "seed")
    if not isinstance(count, int | np.integer) or count < 1:
        raise InvalidValueError(f"count must be an integer >= 1, got {count!r}", "count")
    if not (math.isfinite(density) and density >= 0):
        raise InvalidValueError(f"density must be >= 0 obstacles per 100 m, got {density!r}", "density")
    low, high = speed_range
    if not (math.isfinite(low) and math.isfinite(high) and 0 < low <= high <= 70):
        raise InvalidValueError(
            f"speed range must satisfy 0 < speed_min <= speed_max <= 70 m/s, got [{low!r}, {high!r}]",
            "speed_range",
        )
    for name, value in (("moving_fraction", moving_fraction), ("curve_fraction", curve_fraction)):
        if not (0.0 <= value <= 1.0):
            raise InvalidValueError(f"{name} must be in [0, 1], got {value!r}", name)
    if not isinstance(max_lanes, int | np.integer) or not 1 <= max_lanes <= 5:
        raise InvalidValueError(f"max_lanes must be an integer in 1..5, got {max_lanes!r}", "max_lanes")


def _one_scenario(
    seed, index, params, preset, density, speed_range, moving_fraction, curve_fraction, max_lanes
) -> Scenario:
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))
    lanes = int(rng.integers(1, max_lanes + 1))
    width = lanes * LANE_WIDTH
    lane_offsets = -width / 2 + LANE_WIDTH * (np.arange(lanes) + 0.5)  # [m], lateral lane centres
    ego_lane = int(rng.integers(lanes))
    ego_offset = float(lane_offsets[ego_lane])
    speed = float(rng.uniform(*speed_range))
    stop_distance = speed**2 / (2.0 * params.a_max)
    length = max(60.0, 1.5 * stop_distance + 40.0)  # [m] of road ahead of the ego

    curvature = 0.0
    if rng.random() < curve_fraction:
        # Smallest radius that keeps the start admissible (and the road's inner edge a proper curve).
        radius_min = max(speed**2 / MAX_LATERAL_ACCELERATION, 1.0 / MAX_START_CURVATURE, 2.0 * width) + width
        curvature = float(rng.choice([-1.0, 1.0]) / (radius_min * rng.uniform(1.0, 3.0)))
    centreline = _Centreline(curvature)
    x0, y0, psi0 = centreline.pose(0.0, ego_offset)[0]
    # The ego's path is the parallel curve at ego_offset, whose curvature is k / (1 - k d).
    yaw_rate = speed * curvature / (1.0 - curvature * ego_offset)
    initial = State(float(x0), float(y0), float(psi0), speed, float(yaw_rate))
    ego_zone = _footprint(initial, params).buffer(EGO_CLEARANCE)

    # A curve's edges are sampled every 2 m (chord error below 1 cm for radii above 50 m).
    s_samples = np.array([-ROAD_BEHIND, length]) if curvature == 0 else np.arange(-ROAD_BEHIND, length + 1e-9, 2.0)
    left = centreline.pose(s_samples, width / 2)[:, :2]
    right = centreline.pose(s_samples, -width / 2)[:, :2]
    road = Road(((tuple(map(tuple, np.vstack([right, left[::-1]]).round(6))),),))

    horizon = math.ceil(speed / params.a_max + 2.0)  # [s], the ego has stopped well before
    times = np.arange(0.0, horizon + 1e-9, STATE_STEP)
    obstacle_count = int(rng.poisson(density * length / 100.0))
    obstacles: list[Obstacle] = []
    placed = [ego_zone]
    for number in range(obstacle_count):
        moving = bool(rng.random() < moving_fraction)
        for _attempt in range(_PLACEMENT_ATTEMPTS):
            obstacle = _random_obstacle(
                rng,
                f"obs-{number}",
                moving,
                centreline,
                lane_offsets,
                ego_offset,
                width,
                length,
                speed,
                times,
            )
            footprint = obstacle.world_polygon_at(0.0)
            if not any(footprint.intersects(other) for other in placed):
                obstacles.append(obstacle)
                placed.append(footprint)
                break
    kind = (
        "straight road"
        if curvature == 0
        else f"{'left' if curvature > 0 else 'right'} curve of radius {abs(1 / curvature):.0f} m"
    )
    return Scenario(
        name=f"gen-{seed}-{index:05d}",
        vehicle=params,
        initial_state=initial,
        obstacles=tuple(obstacles),
        road=road,
        description=(
            f"Generated: {kind}, {lanes} lane(s) of {LANE_WIDTH} m, ego in lane {ego_lane + 1} at "
            f"{speed:.1f} m/s, {len(obstacles)} obstacle(s) "
            f"({sum(not o.is_static for o in obstacles)} moving)."
        ),
        source=f"generator:seed={seed},index={index},density={density},speed_range=[{speed_range[0]}, "
        f"{speed_range[1]}],moving_fraction={moving_fraction}",
        vehicle_preset=preset,
    )


def _footprint(state: State, params: VehicleParams) -> shapely.Polygon:
    corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * (params.length / 2, params.width / 2)
    rotation = np.array([[math.cos(state.psi), -math.sin(state.psi)], [math.sin(state.psi), math.cos(state.psi)]])
    return shapely.Polygon(corners @ rotation.T + (state.x, state.y))


def _states(poses: np.ndarray, times: np.ndarray) -> tuple[ObstacleState, ...]:
    return tuple(
        ObstacleState(float(t), *(round(float(v), 6) for v in pose)) for t, pose in zip(times, poses, strict=True)
    )


def _random_obstacle(
    rng, obstacle_id, moving, centreline, lane_offsets, ego_offset, width, length, ego_speed, times
) -> Obstacle:
    s = float(rng.uniform(5.0, length))
    lane = float(rng.choice(lane_offsets))
    if not moving:
        kind = rng.choice(["car", "pedestrian", "debris"], p=[0.6, 0.2, 0.2])
        if kind == "car":
            # Parked in the lane or half on its edge (as in a narrow street).
            lateral = lane + float(rng.choice([0.0, -0.9, 0.9]))
            return Obstacle(
                obstacle_id, Rectangle(*CAR_SIZE), _states(centreline.pose(s, lateral), times[:1]), type="car"
            )
        if kind == "pedestrian":
            lateral = float(rng.uniform(-width / 2, width / 2))
            return Obstacle(
                obstacle_id,
                Circle(PEDESTRIAN_RADIUS),
                _states(centreline.pose(s, lateral), times[:1]),
                type="pedestrian",
            )
        x, y, heading = centreline.pose(s, float(rng.uniform(-width / 2, width / 2)))[0]
        vertex_count = int(rng.integers(3, 7))
        angles = np.sort(rng.uniform(0.0, 2.0 * np.pi, vertex_count))
        radii = rng.uniform(0.3, 0.8, vertex_count)
        points = np.column_stack([x + radii * np.cos(angles + heading), y + radii * np.sin(angles + heading)])
        hull = shapely.MultiPoint(points).convex_hull
        if not isinstance(hull, shapely.Polygon) or hull.area < 0.05:
            hull = shapely.Point(x, y).buffer(0.4, quad_segs=2)
        corners = np.asarray(hull.exterior.coords)[:-1].round(6)
        return Obstacle(obstacle_id, Polygon(tuple(map(tuple, corners))))
    kind = rng.choice(["along", "oncoming", "crossing"], p=[0.5, 0.3, 0.2])
    if kind == "oncoming" and len(lane_offsets) < 2:
        kind = "along"
    if kind == "crossing":
        side = float(rng.choice([-1.0, 1.0]))
        walking = float(rng.uniform(0.8, 2.0))  # [m/s]
        lateral = side * (width / 2 + 1.0) - side * walking * times
        poses = centreline.pose(np.full(times.shape, s), lateral)
        poses[:, 2] -= side * np.pi / 2  # facing across the road
        return Obstacle(
            obstacle_id, Circle(PEDESTRIAN_RADIUS), _states(poses, times), hold_last=True, type="pedestrian"
        )
    if kind == "oncoming":
        # Oncoming traffic uses another lane than the ego's (a head-on wrong-way driver is not the point).
        lane = float(rng.choice(lane_offsets[np.abs(lane_offsets - ego_offset) > 1e-9]))
        speed = float(rng.uniform(0.3, 1.0) * ego_speed)
        poses = centreline.pose(s + 20.0 - speed * times, lane)
        poses[:, 2] += np.pi
    else:
        speed = float(rng.uniform(0.0, 0.8) * ego_speed)
        poses = centreline.pose(s + speed * times, lane)
    return Obstacle(obstacle_id, Rectangle(*CAR_SIZE), _states(poses, times), type="car")
