"""Space-time collision checking of batches of ego trajectories against static and moving obstacles and the road.

This is the only module of the project that imports ``fcl``.  Units: m, s, rad.

``check_trajectories(scenario_or_world, t, poses)`` checks K ego trajectories sampled at common times ``t`` (T,),
``poses`` (K, T, 3) = x, y, psi of the ego reference point (the centre of its ``length`` x ``width`` footprint).
What holds, under the motion model between samples of docs/collision.md (constant turn rate and speed, or any
path whose acceleration is bounded by the same margin; obstacles exactly as their states say):

* no collision is missed: each interval's footprint sweep is covered by the hull of its end footprints grown by
  a margin, and a pair is decided by a 2-axis pre-filter, a separating-axis test (SAT), or FCL for the near
  contacts the SAT cannot decide;
* a reported collision means the true footprint came within ``CollisionReport.false_alarm_bound`` of it;
* ``min_clearance`` is a signed lower bound of the true clearance, capped at ``clearance_horizon``;
* ``off_road`` is exact up to the same margin (the sweep touches the drivable area's boundary, or the start is
  outside it).

The per-pair work runs in the numba kernel ``planner._collision_kernels.check_batch``; the obstacle side is built
once per world and cached per time grid (uniform grids are slices of one base grid per step).  The proofs and
the details: docs/collision.md.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import fcl
import numpy as np
import shapely

from primitives import FailsafeError

from . import _collision_kernels as kernels

CONTACT_TOLERANCE = 1e-5
"""Added to every sweep margin, [m]: absorbs FCL's GJK tolerance (about 1e-6 m) and rounding, so that a
grazing contact is reported as a collision rather than missed."""

DEFAULT_CLEARANCE_HORIZON = 2.0
"""Default cap of ``min_clearance``, [m]; obstacle pairs farther apart than this are not measured."""

EGO_HALF_HEIGHT = 1.0  # [m], z half-extent of the ego prism: strictly more than the obstacles' so that 3D = 2D
OBSTACLE_HALF_HEIGHT = 0.5  # [m]
_CHUNK = 6  # sample intervals per time chunk of the broad phase
_NEAR_CAPACITY = 64  # near-contact rows the kernel holds beyond 4 per trajectory (more: it runs again)
MAX_CONVEX_PART_VERTICES = 8  # convex polygons with more vertices are cut into triangles (keeps SAT arrays small)
_ROAD = -1  # obstacle index of the road-boundary pseudo obstacle


class CollisionInputError(FailsafeError):
    """Bad input to the collision checker (shapes, NaN, times); the message names the argument and value."""


# ----------------------------------------------------------------------------------------------- report


@dataclass(frozen=True)
class CollisionReport:
    """Outcome of :func:`check_trajectories` for K trajectories.

    Attributes
    ----------
    collides : (K,) bool ndarray
    first_collision_time : (K,) float ndarray, [s]
        t_i (absolute: ``t_offset + t[i]``) of the first sample interval whose sweep touches an obstacle; nan
        when clear.
    obstacle_ids : list of (str or None)
        The obstacle of that first collision (for an overlap the SAT decided: the deepest one in that interval;
        for a near contact: the one FCL found).
    min_clearance : (K,) float ndarray, [m]
        Signed lower bound of the clearance (see the module docstring), capped at ``clearance_horizon``.
    off_road : (K,) bool ndarray
    first_off_road_time : (K,) float ndarray, [s]
        nan when the trajectory stays on the road (or the scenario has no road).
    margin : (K,) float ndarray, [m]
        Largest sweep inflation for each trajectory: the ego's own over all intervals and those of the obstacle
        pairs within contact reach examined for the decision (intervals up to the first collision).
    false_alarm_bound : (K,) float ndarray, [m]
        A reported collision means the true footprint came within this distance of the obstacle (see above);
        over the same intervals and pairs as ``margin``.
    clearance_is_lower_bound : bool
        Always True: ``min_clearance`` never exceeds the true clearance.
    clearance_horizon : float, [m]
    """

    collides: np.ndarray
    first_collision_time: np.ndarray
    obstacle_ids: list[str | None]
    min_clearance: np.ndarray
    off_road: np.ndarray
    first_off_road_time: np.ndarray
    margin: np.ndarray
    false_alarm_bound: np.ndarray
    clearance_is_lower_bound: bool = True
    clearance_horizon: float = DEFAULT_CLEARANCE_HORIZON

    @property
    def valid(self) -> np.ndarray:
        """(K,) bool: neither colliding nor off the road."""
        return ~(self.collides | self.off_road)


# ----------------------------------------------------------------------------------------- geometry helpers


def footprint_corners(poses: np.ndarray, length: float, width: float) -> np.ndarray:
    """Corners of ``length`` x ``width`` rectangles centred on ``poses``.

    Parameters
    ----------
    poses : (..., 3) ndarray
        x [m], y [m], psi [rad].
    length, width : float, [m]

    Returns
    -------
    (..., 4, 2) ndarray
        Counter-clockwise corners, front-left first.
    """
    poses = np.asarray(poses, dtype=float)
    cos_psi, sin_psi = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    a, b = 0.5 * length * cos_psi, 0.5 * width * sin_psi  # x offsets of the half length and the half width
    e, f = 0.5 * length * sin_psi, 0.5 * width * cos_psi  # y offsets
    x, y = poses[..., 0], poses[..., 1]
    out = np.empty((*poses.shape[:-1], 4, 2))
    out[..., 0, 0], out[..., 0, 1] = x + a - b, y + e + f
    out[..., 1, 0], out[..., 1, 1] = x - a - b, y - e + f
    out[..., 2, 0], out[..., 2, 1] = x - a + b, y - e - f
    out[..., 3, 0], out[..., 3, 1] = x + a + b, y + e - f
    return out


def _convex_hull_ccw(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (Andrew's monotone chain) of a few points (N, 2); used only for FCL shapes."""
    pts = sorted(map(tuple, np.round(points, 12)))
    if len(pts) <= 2:
        return np.array(pts)

    def half_chain(sequence: Iterable[tuple[float, float]]) -> list[tuple[float, float]]:
        chain: list[tuple[float, float]] = []
        for p in sequence:
            while (
                len(chain) >= 2
                and (
                    (chain[-1][0] - chain[-2][0]) * (p[1] - chain[-2][1])
                    - (chain[-1][1] - chain[-2][1]) * (p[0] - chain[-2][0])
                )
                <= 0.0
            ):
                chain.pop()
            chain.append(p)
        return chain

    lower = half_chain(pts)
    upper = half_chain(reversed(pts))
    return np.array(lower[:-1] + upper[:-1])


def _prism_faces(n: int) -> np.ndarray:
    """FCL face list of an n-gon prism (vertices 0..n-1 bottom, n..2n-1 top), cached per n."""
    faces = _PRISM_FACES.get(n)
    if faces is None:
        flat = [n, *range(n - 1, -1, -1), n, *range(n, 2 * n)]
        for i in range(n):
            j = (i + 1) % n
            flat += [4, i, j, n + j, n + i]
        faces = _PRISM_FACES[n] = np.array(flat, dtype=np.int64)
    return faces


_PRISM_FACES: dict[int, np.ndarray] = {}


def _prism_convex(polygon_ccw: np.ndarray, half_height: float) -> fcl.Convex:
    """FCL convex prism over a counter-clockwise convex polygon (N >= 3, [m]) from -half_height to +half_height."""
    n = len(polygon_ccw)
    vertices = np.empty((2 * n, 3))
    vertices[:n, :2] = polygon_ccw
    vertices[n:, :2] = polygon_ccw
    vertices[:n, 2] = -half_height
    vertices[n:, 2] = half_height
    return fcl.Convex(vertices, n + 2, _prism_faces(n))


def _ego_sweep_object(points: np.ndarray) -> fcl.CollisionObject:
    """FCL object of the convex hull of ego corner points (N, 2) in world coordinates, [m]."""
    hull = _convex_hull_ccw(points)
    if len(hull) < 3:  # a degenerate (zero-size) footprint cannot happen for length, width > 0
        raise CollisionInputError(f"degenerate ego sweep with corners {points.tolist()}")
    return fcl.CollisionObject(_prism_convex(hull, EGO_HALF_HEIGHT), fcl.Transform())


def _transform(pose: np.ndarray) -> fcl.Transform:
    """FCL transform of a planar pose (x [m], y [m], psi [rad])."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return fcl.Transform(rotation, np.array([pose[0], pose[1], 0.0]))


def _convex_parts(polygon: shapely.Polygon) -> list[np.ndarray]:
    """Convex pieces (each (n, 2), counter-clockwise, [m]) whose union is ``polygon``."""
    polygon = shapely.normalize(shapely.simplify(polygon, 0.0))
    ring = np.asarray(polygon.exterior.coords)[:-1]
    is_convex = not polygon.interiors and abs(polygon.convex_hull.area - polygon.area) <= 1e-12 * max(polygon.area, 1.0)
    if is_convex and len(ring) <= MAX_CONVEX_PART_VERTICES:
        return [_convex_hull_ccw(ring)]
    triangles = shapely.get_parts(shapely.constrained_delaunay_triangles(polygon))
    return [_convex_hull_ccw(np.asarray(tri.exterior.coords)[:-1]) for tri in triangles if tri.area > 0.0]


# ------------------------------------------------------------------------------------------------- world


@dataclass
class _TimeGridCache:
    """Obstacle-side arrays for one time grid ``t`` (T,): computed once, reused by every call on that grid."""

    poses: np.ndarray  # (N, T, 3) obstacle poses at t (clamped to the present interval)
    interval_present: np.ndarray  # (N, T-1) bool: present at some time in [t_i, t_i+1]
    kink_position: np.ndarray  # (N, T-1) [m] deviation of the true position from the chord
    kink_heading: np.ndarray  # (N, T-1) [rad] deviation of the true heading from the chord
    part_boxes: np.ndarray  # (P, T-1, 4) world AABB of each part over each interval (xmin, ymin, xmax, ymax)
    part_obstacle: np.ndarray  # (P,) the world's part owners (_ROAD for road segments)
    derived: dict = field(default_factory=dict)  # kernel tables and part boxes per set of active obstacles
    # (unused on a slice: the kernel gets its base grid's)
    base: _TimeGridCache | None = None  # a slice of this uniform base grid ...
    offset: int = 0  # ... from this sample on

    @property
    def part_total_boxes(self) -> np.ndarray:
        """(P, 4) union of each part's boxes over its present intervals (+inf, +inf, -inf, -inf: never)."""
        present = np.ones(self.part_boxes.shape[:2], dtype=bool)
        is_obstacle = self.part_obstacle >= 0
        present[is_obstacle] = self.interval_present[self.part_obstacle[is_obstacle]]
        masked = np.where(present[..., None], self.part_boxes, np.array([np.inf, np.inf, -np.inf, -np.inf]))
        return np.concatenate([masked[..., :2].min(axis=1), masked[..., 2:].max(axis=1)], axis=-1)


class CollisionWorld:
    """The obstacle side of the check, built once per scenario.

    Static obstacles live in an FCL ``DynamicAABBTreeCollisionManager`` at their world pose; moving obstacles
    are FCL objects in their local frame that are placed at their pose for each time step they are tested at.
    Each obstacle is also held as convex parts (vertices in the obstacle's local frame, radius > 0 for discs)
    for the compiled broad phase and the SAT gap (packed into arrays for the kernels).

    Parameters
    ----------
    obstacles : sequence of scenarios.model.Obstacle
    road_geometry : shapely Polygon or MultiPolygon, optional
        The drivable area; None means no road constraint.
    vehicle_size : (length, width), [m], optional
        The ego footprint used when a call does not give one.
    """

    def __init__(
        self, obstacles: Sequence[Any] = (), road_geometry: Any = None, vehicle_size: tuple[float, float] | None = None
    ) -> None:
        self.vehicle_size = None if vehicle_size is None else (float(vehicle_size[0]), float(vehicle_size[1]))
        self.obstacles = tuple(obstacles)
        self.ids: tuple[str, ...] = tuple(o.id for o in self.obstacles)
        self._id_or_none: tuple[str | None, ...] = (*self.ids, None)  # index -1: None
        self.is_static = np.array([o.is_static for o in self.obstacles], dtype=bool)
        part_vertices: list[np.ndarray] = []
        part_radius: list[float] = []
        part_obstacle: list[int] = []
        self._fcl_parts: list[list[fcl.CollisionObject]] = []
        self._fcl_geometries: list[list[Any]] = []
        for index, obstacle in enumerate(self.obstacles):
            pieces, geometries = self._obstacle_parts(obstacle)
            for vertices, radius in pieces:
                part_vertices.append(vertices)
                part_radius.append(radius)
                part_obstacle.append(index)
            self._fcl_geometries.append(geometries)
            self._fcl_parts.append([fcl.CollisionObject(g, fcl.Transform()) for g in geometries])
        # Static obstacles: placed once, in a broadphase manager.
        self._static_manager = fcl.DynamicAABBTreeCollisionManager()
        self._geometry_owner: dict[int, int] = {}
        static_objects = []
        for index, obstacle in enumerate(self.obstacles):
            if not self.is_static[index]:
                continue
            pose = self._static_pose(obstacle)
            for obj, geometry in zip(self._fcl_parts[index], self._fcl_geometries[index], strict=True):
                obj.setTransform(_transform(pose))
                static_objects.append(obj)
                # python-fcl hands the callback fresh CollisionObject wrappers but the original geometry
                # objects in a DistanceResult, so obstacles are identified by their geometry.
                self._geometry_owner[id(geometry)] = index
        self._static_objects = static_objects  # keep the Python wrappers alive while the manager holds them
        if static_objects:
            self._static_manager.registerObjects(static_objects)
            self._static_manager.setup()
        # Road boundary: segments as two-vertex parts of the pseudo obstacle _ROAD, and an FCL wall mesh.
        self.road_geometry = road_geometry
        self._road_walls: fcl.CollisionObject | None = None
        if road_geometry is not None:
            segments = self._road_segments(road_geometry)
            for a, b in segments:
                part_vertices.append(np.array([a, b]))
                part_radius.append(0.0)
                part_obstacle.append(_ROAD)
            self._road_walls = self._wall_mesh(segments)
            shapely.prepare(road_geometry)
        self.part_vertices = part_vertices
        self.part_radius = np.array(part_radius, dtype=float)
        self.part_obstacle = np.array(part_obstacle, dtype=np.int64)
        self.part_count = np.array([len(v) for v in part_vertices], dtype=np.int64)
        # Bounding radius of each part about its obstacle's local origin (for moving obstacles' AABBs), [m].
        self.part_reach = (
            np.array([float(np.max(np.hypot(*v.T))) + r for v, r in zip(part_vertices, part_radius, strict=True)])
            if part_vertices
            else np.zeros(0)
        )
        # Vertices (P, V, 2) and unit edge normals (P, V, 2), zero-padded to the largest count V, for the kernels.
        # Antiparallel normal duplicates are dropped (a rectangle keeps 2, a road segment 1: the SAT separation
        # along -n equals that along n); ``part_axes`` is the number kept.
        n_parts, widest = len(part_vertices), int(self.part_count.max(initial=1))
        self.part_vertices_padded = np.zeros((n_parts, widest, 2))
        self.part_normals = np.zeros((n_parts, widest, 2))
        self.part_axes = np.zeros(n_parts, dtype=np.int64)
        for p, vertices in enumerate(part_vertices):
            self.part_vertices_padded[p, : len(vertices)] = vertices
            if len(vertices) < 2:
                continue
            edges = np.roll(vertices, -1, axis=0) - vertices
            length = np.hypot(edges[:, 0], edges[:, 1])
            length[length < 1e-12] = 1.0
            kept: list[np.ndarray] = []
            for normal in np.stack([-edges[:, 1], edges[:, 0]], axis=-1) / length[:, None]:
                if not any(abs(normal[0] * m[1] - normal[1] * m[0]) <= 1e-15 and normal @ m < 0.0 for m in kept):
                    kept.append(normal)
            self.part_normals[p, : len(kept)] = kept
            self.part_axes[p] = len(kept)
        # Two pre-filter axes per part (unit, in the obstacle's local frame) and the part's extent along each:
        # the local x and y axes, or for road segments their normal and direction.
        self.prefilter_axes = np.zeros((len(part_vertices), 2, 2))
        self.prefilter_extent = np.zeros((len(part_vertices), 2, 2))  # (P, axis, lo/hi), [m]
        for p, (v, r) in enumerate(zip(part_vertices, part_radius, strict=True)):
            axes = np.eye(2)
            if part_obstacle[p] == _ROAD:
                d = (v[1] - v[0]) / np.hypot(*(v[1] - v[0]))
                axes = np.array([[-d[1], d[0]], d])
            proj = v @ axes.T  # (n, 2)
            self.prefilter_axes[p] = axes
            self.prefilter_extent[p, :, 0] = proj.min(axis=0) - r
            self.prefilter_extent[p, :, 1] = proj.max(axis=0) + r
        # Centre and half extent (P, 2) of rectangle parts (along the local axes) and road segments (half the
        # segment vector), for the closed-form projections of _sat_decide.
        self.part_centre = np.zeros((len(part_vertices), 2))
        self.part_half = np.zeros((len(part_vertices), 2))
        for p, v in enumerate(part_vertices):
            if part_obstacle[p] == _ROAD:
                self.part_centre[p], self.part_half[p] = 0.5 * (v[0] + v[1]), 0.5 * (v[1] - v[0])
            else:
                lo, hi = v.min(axis=0), v.max(axis=0)
                self.part_centre[p], self.part_half[p] = 0.5 * (lo + hi), 0.5 * (hi - lo)
        # Road segments' end points (P, 4): ax, ay, bx, by (zeros for other parts).
        self.segment_ends = np.zeros((len(part_vertices), 4))
        for p, v in enumerate(part_vertices):
            if part_obstacle[p] == _ROAD:
                self.segment_ends[p] = v.ravel()
        # Parts for the certain-overlap test of the pre-filter: 1 = the part is the box of its pre-filter
        # extents (rectangles), 2 = a road segment (zero extent along its normal), 0 = neither.
        self.prefilter_kind = np.zeros(len(part_vertices), dtype=np.int64)
        for p, (v, r) in enumerate(zip(part_vertices, part_radius, strict=True)):
            if part_obstacle[p] == _ROAD:
                self.prefilter_kind[p] = 2
            elif r == 0.0 and len(v) == 4:
                lo, hi = self.prefilter_extent[p, :, 0], self.prefilter_extent[p, :, 1]
                box = {(x, y) for x in (lo[0], hi[0]) for y in (lo[1], hi[1])}
                if len(box) == 4 and {(float(x), float(y)) for x, y in v} == box:
                    self.prefilter_kind[p] = 1
        # The part arrays packed for the kernels (layout: planner._collision_kernels).
        self.part_int = (
            np.column_stack([self.part_obstacle, self.prefilter_kind, self.part_count, self.part_axes])
            .astype(np.int64)
            .reshape(n_parts, 4)
        )
        self.part_float = np.column_stack(
            [
                self.prefilter_axes.reshape(n_parts, 4),
                self.prefilter_extent.reshape(n_parts, 4),
                self.part_centre,
                self.part_half,
                self.segment_ends,
                self.part_radius,
            ]
        ).reshape(n_parts, kernels.PART_FLOATS)
        self._grid_cache: OrderedDict[bytes, _TimeGridCache] = OrderedDict()
        self._base_grids: dict[float, _TimeGridCache] = {}  # per step: the uniform grid from t = 0 (see time_grid)
        self._active_masks: dict[frozenset[str], np.ndarray] = {}
        # the owner of each part and -1 last, so that the kernel's "no part" (-1) maps to "no obstacle" (-1)
        self._part_owner = np.append(self.part_obstacle, -1)

    def active_mask(self, excluded: frozenset[str]) -> np.ndarray:
        """(N,) bool: the obstacles not in ``excluded`` (cached per set)."""
        mask = self._active_masks.get(excluded)
        if mask is None:
            mask = np.array([i not in excluded for i in self.ids], dtype=bool)
            if len(self._active_masks) < 16:
                self._active_masks[excluded] = mask
        return mask

    # -------------------------------------------------------------------------------------- construction

    @classmethod
    def from_scenario(cls, scenario: Any, *, exclude_ids: Iterable[str] = frozenset()) -> CollisionWorld:
        """World of ``scenario``'s obstacles (minus ``exclude_ids``) and its road."""
        excluded = frozenset(exclude_ids)
        obstacles = [o for o in scenario.obstacles if o.id not in excluded]
        road = None if scenario.road is None else scenario.road.geometry
        return cls(obstacles, road, vehicle_size=(scenario.vehicle.length, scenario.vehicle.width))

    @staticmethod
    def _static_pose(obstacle: Any) -> np.ndarray:
        if not obstacle.states:
            return np.zeros(3)
        s = obstacle.states[0]
        return np.array([s.x, s.y, s.psi], dtype=float)

    @staticmethod
    def _obstacle_parts(obstacle: Any) -> tuple[list[tuple[np.ndarray, float]], list[Any]]:
        """Convex parts (local vertices, radius) and FCL geometries (local frame) of an obstacle."""
        shape = obstacle.shape
        if hasattr(shape, "radius"):
            radius = float(shape.radius)
            return [(np.zeros((1, 2)), radius)], [fcl.Cylinder(radius, 2 * OBSTACLE_HALF_HEIGHT)]
        if hasattr(shape, "length") and hasattr(shape, "width"):
            a, b = 0.5 * float(shape.length), 0.5 * float(shape.width)
            vertices = np.array([[a, b], [-a, b], [-a, -b], [a, -b]])
            return [(vertices, 0.0)], [fcl.Box(2 * a, 2 * b, 2 * OBSTACLE_HALF_HEIGHT)]
        pieces = _convex_parts(shapely.Polygon(shape.points))
        return [(p, 0.0) for p in pieces], [_prism_convex(p, OBSTACLE_HALF_HEIGHT) for p in pieces]

    @staticmethod
    def _road_segments(geometry: Any) -> list[tuple[np.ndarray, np.ndarray]]:
        segments = []
        for polygon in shapely.get_parts(geometry):
            for ring in [polygon.exterior, *polygon.interiors]:
                coords = np.asarray(ring.coords)
                for a, b in zip(coords[:-1], coords[1:], strict=True):
                    if np.any(a != b):
                        segments.append((a, b))
        return segments

    @staticmethod
    def _wall_mesh(segments: list[tuple[np.ndarray, np.ndarray]]) -> fcl.CollisionObject:
        """A BVH mesh of vertical walls on the road boundary (2 triangles per segment)."""
        h = OBSTACLE_HALF_HEIGHT
        vertices = np.array([[*p, z] for a, b in segments for p, z in ((a, -h), (b, -h), (b, h), (a, h))])
        base = 4 * np.arange(len(segments))[:, None]
        triangles = np.vstack([base + [0, 1, 2], base + [0, 2, 3]])
        mesh = fcl.BVHModel()
        mesh.beginModel(len(vertices), len(triangles))
        mesh.addSubModel(vertices, triangles)
        mesh.endModel()
        return fcl.CollisionObject(mesh, fcl.Transform())

    # ----------------------------------------------------------------------------------- time-grid arrays

    def prepare(self, dt: float, duration: float) -> None:
        """Build the obstacle side of every uniform grid k * dt up to ``duration`` [s] now (the base grid that
        their checks slice, see :meth:`time_grid`, with the kernel's tables and boxes for all obstacles
        active), e.g. before a time budget starts."""
        grid = self.time_grid(np.arange(int(math.ceil(duration / dt)) + 2) * dt)
        base = grid.base if grid.base is not None else grid
        _grid_tables(base)
        _grid_boxes(self, base, self.active_mask(frozenset()))

    def time_grid(self, t: np.ndarray) -> _TimeGridCache:
        """Obstacle poses, presence, kink deviations and part AABBs on the grid ``t`` (cached, LRU of 64).

        A uniform grid t = (m0 + k) * step (the planner's: every node at a multiple of its dt) is a slice of one
        base grid per step, computed once for as long as needed, so a new time offset costs a slice, not a
        recomputation (the sliced arrays are the ones the grid itself would give, up to rounding of t)."""
        key = t.tobytes()
        cached = self._grid_cache.get(key)
        if cached is not None:
            self._grid_cache.move_to_end(key)
            return cached
        # a base grid keeps (parts x samples) boxes: long ones (late offsets, many road segments) are not kept
        max_samples = max(256, _MAX_BASE_BOXES // max(1, len(self.part_vertices)))
        uniform = _uniform_grid(t, max_samples)
        if uniform is None:
            cached = self._compute_grid(t)
        else:
            step, first = uniform
            base = self._base_grids.get(step)
            if base is None or base.poses.shape[1] < first + len(t):  # grow by doubling (first + len(t) fits)
                length = min(max(first + len(t), 2 * base.poses.shape[1] if base is not None else 0, 64), max_samples)
                base = self._base_grids[step] = self._compute_grid(np.arange(length) * step)
            cached = _slice_grid(base, first, len(t))
        self._grid_cache[key] = cached
        if len(self._grid_cache) > 64:
            self._grid_cache.popitem(last=False)
        return cached

    def _compute_grid(self, t: np.ndarray) -> _TimeGridCache:
        """:meth:`time_grid` computed from the obstacles' states (not cached)."""
        n_obstacles, n_times = len(self.obstacles), len(t)
        poses = np.zeros((n_obstacles, n_times, 3))
        interval_present = np.ones((n_obstacles, n_times - 1), dtype=bool)
        kink_position = np.zeros((n_obstacles, n_times - 1))
        kink_heading = np.zeros((n_obstacles, n_times - 1))
        for j, obstacle in enumerate(self.obstacles):
            if self.is_static[j]:
                poses[j] = self._static_pose(obstacle)
                continue
            first, last = obstacle.present_interval
            # Poses at clamped times: the obstacle model's own interpolation, held at its ends.
            poses[j], _ = obstacle.poses_at(np.clip(t, first, obstacle.states[-1].t))
            interval_present[j] = (t[1:] >= first) & (t[:-1] <= last)
            # Kinks: state times strictly inside an interval, where the true path leaves the chord.
            state_times = np.array([s.t for s in obstacle.states])
            interval = np.searchsorted(t, state_times, side="right") - 1
            inside = (interval >= 0) & (interval < n_times - 1)
            inside &= state_times > t[np.clip(interval, 0, n_times - 1)]
            if np.any(inside):
                tau, i = state_times[inside], interval[inside]
                s = ((tau - t[i]) / (t[i + 1] - t[i]))[:, None]
                chord = (1.0 - s) * poses[j, i] + s * poses[j, i + 1]
                true_pose, _ = obstacle.poses_at(tau)
                np.maximum.at(kink_position[j], i, np.hypot(*(true_pose[:, :2] - chord[:, :2]).T))
                np.maximum.at(kink_heading[j], i, np.abs(true_pose[:, 2] - chord[:, 2]))
        part_boxes = np.zeros((len(self.part_vertices), n_times - 1, 4))
        for p, vertices in enumerate(self.part_vertices):
            j = self.part_obstacle[p]
            if j == _ROAD or self.is_static[j]:
                pose = np.zeros(3) if j == _ROAD else poses[j, 0]
                c, s = math.cos(pose[2]), math.sin(pose[2])
                world = vertices @ np.array([[c, s], [-s, c]]) + pose[:2]
                r = self.part_radius[p]
                box = np.concatenate([world.min(axis=0) - r, world.max(axis=0) + r])
                part_boxes[p] = box
                continue
            # Moving part: the union of its world AABBs at both ends of each interval, grown by the deviation of
            # a vertex from its chord (|u| dphi^2 / 8 for the linear pose interpolation, |u| = part reach) and
            # by the kinks (e_pos + |u| e_psi), see the module docstring.
            c, s = np.cos(poses[j, :, 2]), np.sin(poses[j, :, 2])  # (T,)
            wx = poses[j, :, 0, None] + c[:, None] * vertices[:, 0] - s[:, None] * vertices[:, 1]  # (T, n)
            wy = poses[j, :, 1, None] + s[:, None] * vertices[:, 0] + c[:, None] * vertices[:, 1]
            xmin, xmax, ymin, ymax = wx.min(axis=1), wx.max(axis=1), wy.min(axis=1), wy.max(axis=1)
            dphi = np.abs(poses[j, 1:, 2] - poses[j, :-1, 2])
            reach_p = self.part_reach[p]
            grow = (
                self.part_radius[p]
                + reach_p * dphi**2 / 8.0
                + kink_position[j]
                + reach_p * np.minimum(kink_heading[j], 2.0)
                + 1e-9 * (1.0 + np.abs(poses[j, 1:, :2]).max(1))
            )
            part_boxes[p, :, 0] = np.minimum(xmin[:-1], xmin[1:]) - grow
            part_boxes[p, :, 1] = np.minimum(ymin[:-1], ymin[1:]) - grow
            part_boxes[p, :, 2] = np.maximum(xmax[:-1], xmax[1:]) + grow
            part_boxes[p, :, 3] = np.maximum(ymax[:-1], ymax[1:]) + grow
        return _TimeGridCache(poses, interval_present, kink_position, kink_heading, part_boxes, self.part_obstacle)


_MAX_BASE_BOXES = 2_000_000  # parts x samples of a base grid (64 MB of boxes); longer grids are computed


def _uniform_grid(t: np.ndarray, max_samples: int) -> tuple[float, int] | None:
    """(step [s], m0) when ``t`` is (m0 + k) * step for k = 0..T-1 with an integer m0 >= 0 (to 1e-9 of a step)
    and m0 + T <= ``max_samples``, else None.  The step is rounded to 1e-12 s so that grids of the same dt share
    one base grid."""
    if len(t) < 2:
        return None
    step = round(float(t[1] - t[0]), 12)
    if not step > 0.0:
        return None
    first = round(float(t[0]) / step)
    if first < 0 or abs(float(t[0]) / step - first) > 1e-9 or first + len(t) > max_samples:
        return None
    expected = (first + np.arange(len(t))) * step
    if np.max(np.abs(t - expected)) > 1e-9 * step:
        return None
    return step, first


def _slice_grid(base: _TimeGridCache, first: int, n_times: int) -> _TimeGridCache:
    """The samples first .. first + n_times - 1 of a base grid and the intervals between them (views)."""
    samples, intervals = slice(first, first + n_times), slice(first, first + n_times - 1)
    return _TimeGridCache(
        base.poses[:, samples],
        base.interval_present[:, intervals],
        base.kink_position[:, intervals],
        base.kink_heading[:, intervals],
        base.part_boxes[:, intervals],
        base.part_obstacle,
        base=base,
        offset=first,
    )


# ---------------------------------------------------------------------------------------- input checking


def _validate(t: Any, poses: Any) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or len(t) < 1:
        raise CollisionInputError(f"t must be a 1-D array of at least 1 time [s], got shape {t.shape}")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise CollisionInputError(f"t must be finite, got t[{bad[0]}] = {float(t[bad[0]])!r}")
    if t[0] != 0.0:
        raise CollisionInputError(f"t[0] must be 0 s, got {float(t[0])!r}")
    steps = np.flatnonzero(np.diff(t) <= 0.0)
    if steps.size:
        i = steps[0] + 1
        raise CollisionInputError(
            f"t must be strictly increasing, got t[{i}] = {float(t[i])!r} <= t[{i - 1}] = {float(t[i - 1])!r}"
        )
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 3 or poses.shape[1:] != (len(t), 3):
        raise CollisionInputError(
            f"poses must have shape (K, {len(t)}, 3) (x, y, psi at the {len(t)} times of t), got {poses.shape}"
        )
    if not np.isfinite(poses).all():
        k, i, c = np.argwhere(~np.isfinite(poses))[0]
        raise CollisionInputError(f"poses must be finite, got poses[{k}, {i}, {c}] = {float(poses[k, i, c])!r}")
    return t, poses


# ------------------------------------------------------------------------------------------- the check

_WORLD_CACHE: OrderedDict[int, tuple[Any, frozenset[str], CollisionWorld]] = OrderedDict()


def _world_for(scenario: Any, exclude_ids: frozenset[str]) -> CollisionWorld:
    """The world of ``scenario`` (cached by identity: the planner checks one scenario thousands of times)."""
    entry = _WORLD_CACHE.get(id(scenario))
    if entry is not None and entry[0] is scenario and entry[1] == exclude_ids:
        _WORLD_CACHE.move_to_end(id(scenario))
        return entry[2]
    world = CollisionWorld.from_scenario(scenario, exclude_ids=exclude_ids)
    _WORLD_CACHE[id(scenario)] = (scenario, exclude_ids, world)
    if len(_WORLD_CACHE) > 16:
        _WORLD_CACHE.popitem(last=False)
    return world


def check_trajectories(
    scenario_or_world: Any,
    t: Any,
    poses: Any,
    *,
    exclude_ids: Iterable[str] | None = None,
    vehicle_size: tuple[float, float] | None = None,
    clearance_horizon: float = DEFAULT_CLEARANCE_HORIZON,
    t_offset: float = 0.0,
) -> CollisionReport:
    """Check K ego trajectories sampled at common times against obstacles and the road (see module docstring).

    Parameters
    ----------
    scenario_or_world : scenarios.model.Scenario or CollisionWorld
    t : (T,) array_like, [s]
        Strictly increasing, t[0] == 0.
    poses : (K, T, 3) array_like
        x [m], y [m], psi [rad] of the ego reference point (the footprint centre).
    exclude_ids : iterable of str, optional
        Obstacles to ignore.  For a scenario, None means the default follower policy
        (``scenarios.follower_ids``: vehicles behind the ego are not counted); for a world, None means none.
    vehicle_size : (length, width), [m], optional
        The ego footprint; defaults to the scenario's vehicle (required for a world built without one).
    clearance_horizon : float, [m]
        Cap of ``min_clearance``; larger values examine more pairs (slower).
    t_offset : float, [s]
        Absolute (scenario) time of ``t[0]``: the obstacles are taken at ``t_offset + t`` and the reported
        times (``first_collision_time``, ``first_off_road_time``) are absolute.  Lets a caller check only the
        part of a trajectory after a known-clear prefix.

    Returns
    -------
    CollisionReport
    """
    t, poses = _validate(t, poses)
    poses = np.ascontiguousarray(poses)  # one compiled layout for the kernel
    if not (clearance_horizon >= 0.0 and math.isfinite(clearance_horizon)):
        raise CollisionInputError(f"clearance_horizon must be finite and >= 0 m, got {clearance_horizon!r}")
    if not math.isfinite(t_offset):
        raise CollisionInputError(f"t_offset must be finite, got {t_offset!r}")
    t_offset = float(t_offset)
    if isinstance(scenario_or_world, CollisionWorld):
        world = scenario_or_world
        excluded = frozenset(exclude_ids or ())
    else:
        if exclude_ids is None:
            from scenarios import follower_ids

            exclude_ids = follower_ids(scenario_or_world)
        world = _world_for(scenario_or_world, frozenset(exclude_ids))
        excluded = frozenset()
    if vehicle_size is None:
        if world.vehicle_size is None:
            raise CollisionInputError("vehicle_size (length, width) is required for a world without a vehicle")
        vehicle_size = world.vehicle_size
    length, width = (float(v) for v in vehicle_size)
    if not (length > 0.0 and width > 0.0 and math.isfinite(length) and math.isfinite(width)):
        raise CollisionInputError(f"vehicle_size must be two finite sizes > 0 m, got {vehicle_size!r}")
    if len(t) == 1:  # a single sample: one zero-length interval
        t = np.array([0.0, 0.0])
        poses = np.repeat(poses, 2, axis=1)
        grid_t = np.array([0.0, 1.0]) + t_offset  # any increasing grid; only the pose at t_offset matters
    else:
        grid_t = t + t_offset if t_offset else t
    return _Checker(world, t, grid_t, poses, length, width, excluded, clearance_horizon, t_offset).run()


def check_planned(
    world: CollisionWorld,
    t: np.ndarray,
    poses: np.ndarray,
    vehicle_size: tuple[float, float],
    clearance_horizon: float,
    t_offset: float = 0.0,
) -> CollisionReport:
    """:func:`check_trajectories` on a world for arrays that are valid by construction, without the input checks
    (for the planner's own calls, which check thousands of batches of its model's states).

    The caller guarantees what :func:`check_trajectories` would check: ``t`` (T,) a float ndarray, T >= 2,
    finite, strictly increasing from t[0] = 0 [s]; ``poses`` (K, T, 3) finite float x [m], y [m], psi [rad];
    ``vehicle_size`` two sizes > 0 [m]; ``clearance_horizon`` finite >= 0 [m]; ``t_offset`` finite [s].  The
    report is that of ``check_trajectories(world, t, poses, vehicle_size=..., clearance_horizon=...,
    t_offset=...)``, bit for bit."""
    if len(t) < 2:  # the single-sample special case lives in check_trajectories
        return check_trajectories(
            world, t, poses, vehicle_size=vehicle_size, clearance_horizon=clearance_horizon, t_offset=t_offset
        )
    t_offset = float(t_offset)
    grid_t = t + t_offset if t_offset else t
    return _Checker(
        world,
        t,
        grid_t,
        np.ascontiguousarray(poses),
        float(vehicle_size[0]),
        float(vehicle_size[1]),
        frozenset(),
        clearance_horizon,
        t_offset,
    ).run()


def _grid_tables(grid: _TimeGridCache) -> tuple[np.ndarray, np.ndarray]:
    """Obstacle poses (N, T, 5: x, y, psi, cos, sin) and kinks (N, T-1, 2: e_pos, e_psi) of a grid for the
    kernel (cached on the grid)."""
    tables = grid.derived.get("tables")
    if tables is None:
        poses = grid.poses
        tables = grid.derived["tables"] = (
            np.ascontiguousarray(
                np.stack(
                    [poses[..., 0], poses[..., 1], poses[..., 2], np.cos(poses[..., 2]), np.sin(poses[..., 2])], axis=-1
                )
            ),
            np.ascontiguousarray(np.stack([grid.kink_position, grid.kink_heading], axis=-1)),
        )
    return tables


def _grid_boxes(world: CollisionWorld, grid: _TimeGridCache, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World AABBs of the parts (xmin, ymin, xmax, ymax) on a grid, empty (+inf, +inf, -inf, -inf) where the
    obstacle is absent or not ``active``: per interval (P, T-1, 4) and per time chunk of ``_CHUNK`` intervals
    (P, C, 4).  Not grown by the clearance horizon (the kernel compares the separation with it).  Cached on the
    grid per set of active obstacles."""
    key = active.tobytes()
    cached = grid.derived.get(key)
    if cached is None:
        part_obstacle = world.part_obstacle
        is_obstacle = part_obstacle >= 0
        boxes = grid.part_boxes.copy()
        present = np.ones(boxes.shape[:2], dtype=bool)
        present[is_obstacle] = (
            grid.interval_present[part_obstacle[is_obstacle]] & active[part_obstacle[is_obstacle], None]
        )
        boxes[~present] = (np.inf, np.inf, -np.inf, -np.inf)
        n_parts, n_intervals = boxes.shape[:2]
        n_chunks = -(-n_intervals // _CHUNK)
        padded = np.concatenate([boxes, np.repeat(boxes[:, -1:], n_chunks * _CHUNK - n_intervals, axis=1)], 1)
        padded = padded.reshape(n_parts, n_chunks, _CHUNK, 4)
        chunks = np.concatenate([padded[..., :2].min(axis=2), padded[..., 2:].max(axis=2)], axis=-1)
        cached = grid.derived[key] = (np.ascontiguousarray(boxes), np.ascontiguousarray(chunks))
        if len(grid.derived) > 9:  # the tables and up to 8 sets of active obstacles
            grid.derived.pop(next(k for k in grid.derived if k != "tables"))
    return cached


class _Checker:
    """One call of :func:`check_trajectories` (holds the per-call arrays; not part of the API)."""

    def __init__(
        self,
        world: CollisionWorld,
        t: np.ndarray,
        grid_t: np.ndarray,
        poses: np.ndarray,
        length: float,
        width: float,
        excluded: frozenset[str],
        horizon: float,
        t_offset: float,
    ) -> None:
        self.world, self.t, self.poses = world, t, poses
        self.times = t + t_offset  # absolute sample times, [s] (what the report gives)
        self.length, self.width, self.horizon = length, width, horizon
        self.grid = world.time_grid(grid_t)
        if len(grid_t) != len(t):  # single-sample call: use only the first grid pose
            self.grid = _TimeGridCache(
                self.grid.poses[:, :1].repeat(2, axis=1),
                self.grid.interval_present[:, :1],
                np.zeros_like(self.grid.kink_position[:, :1]),
                np.zeros_like(self.grid.kink_heading[:, :1]),
                self.grid.part_boxes[:, :1],
                world.part_obstacle,
            )
        self.active_obstacle = world.active_mask(excluded)

    def run(self) -> CollisionReport:
        n_traj, n_intervals = self.poses.shape[0], len(self.t) - 1
        world = self.world
        if n_traj == 0:
            empty = np.zeros(0)
            return CollisionReport(
                np.zeros(0, dtype=bool),
                empty,
                [],
                empty,
                np.zeros(0, dtype=bool),
                empty,
                empty,
                empty,
                True,
                self.horizon,
            )
        has_road = world.road_geometry is not None
        if has_road:  # a start outside the road is off road at t[0]; the kernel examines no road pairs then
            start_inside = shapely.contains_xy(world.road_geometry, self.poses[:, 0, 0], self.poses[:, 0, 1])
        else:
            start_inside = np.ones(n_traj, dtype=bool)
        # The obstacle side for this grid and set of active obstacles (for a slice: its base grid's, cached there)
        obs_tables, obs_kink_tables = self._obstacle_tables()
        boxes, chunk_boxes, first = self._part_boxes()
        capacity = _NEAR_CAPACITY + 4 * n_traj  # near contacts are rare; with more, the kernel runs again
        while True:
            (
                sat_hit,
                owner_part,
                sat_off,
                running,
                ego_bounds,
                near_int,
                near_float,
                n_near,
                road_int,
                road_float,
                n_road,
            ) = kernels.check_batch(
                self.poses,
                self.length,
                self.width,
                CONTACT_TOLERANCE,
                self.horizon,
                start_inside,
                obs_tables,
                obs_kink_tables,
                world.part_int,
                world.part_float,
                world.part_vertices_padded,
                world.part_normals,
                boxes,
                chunk_boxes,
                first,
                _CHUNK,
                capacity,
            )
            if max(n_near, n_road) <= capacity:
                break
            capacity = max(n_near, n_road)

        # FCL decides the near contacts (0 < SAT gap <= threshold) before each trajectory's first proven overlap.
        # (Few numpy calls from here on: the planner makes thousands of small checks.)
        first_hit = sat_hit
        owner = world._part_owner[owner_part]  # a new array: FCL's decisions are written into it
        if n_near:
            self._confirm_collisions(near_int[:n_near], near_float[:n_near], first_hit, owner)
        collides = first_hit < n_intervals
        first_time = np.where(collides, self.times[first_hit], np.nan)  # first_hit <= n_intervals: a sample
        ids: list[str | None] = list(map(world._id_or_none.__getitem__, owner.tolist()))  # owner -1: None

        if has_road:
            first_off_i = sat_off
            if n_road:
                self._confirm_off_road(road_int[:n_road], road_float[:n_road], first_off_i)
            off_road = first_off_i < n_intervals
            first_off = np.where(off_road, self.times[first_off_i], np.nan)
        else:
            off_road = np.zeros(n_traj, dtype=bool)
            first_off = np.full(n_traj, np.nan)

        # The running clearance, margin and bound up to each trajectory's first collision interval (the last
        # interval for a clear one): the kernel examined the intervals in time order, so these are exact.
        last = np.minimum(first_hit, n_intervals - 1)
        at_last = running[np.arange(n_traj), last]  # (K, 3)
        clearance = np.minimum(at_last[:, 0], self.horizon)
        clearance = np.where(collides, np.minimum(clearance, 0.0), clearance)
        margin_out = np.fmax(ego_bounds[:, 0], at_last[:, 1])
        bound_out = np.fmax(ego_bounds[:, 1], at_last[:, 2])
        return CollisionReport(
            collides, first_time, ids, clearance, off_road, first_off, margin_out, bound_out, True, self.horizon
        )

    def _obstacle_tables(self) -> tuple[np.ndarray, np.ndarray]:
        """The kernel's obstacle tables of this call's grid (for a slice: its base grid's; the kernel slices)."""
        return _grid_tables(self.grid.base if self.grid.base is not None else self.grid)

    def _part_boxes(self) -> tuple[np.ndarray, np.ndarray, int]:
        """The kernel's part boxes and chunks of this call's grid and active obstacles (for a slice: its base
        grid's), with the grid's first interval in them (the kernel slices the boxes itself)."""
        base = self.grid.base if self.grid.base is not None else self.grid
        boxes, chunks = _grid_boxes(self.world, base, self.active_obstacle)
        return boxes, chunks, 0 if base is self.grid else self.grid.offset

    def _confirm_collisions(
        self, near_int: np.ndarray, near_float: np.ndarray, first_hit: np.ndarray, owner: np.ndarray
    ) -> None:
        """FCL on the near pairs (0 < SAT gap <= threshold; rows k, i, p / gap, margin, q) before each
        trajectory's first SAT-decided collision, in (trajectory, time, gap) order; stop at each trajectory's
        first hit (``first_hit`` and ``owner`` updated in place)."""
        cand_k, cand_i, cand_p = near_int.T
        near = np.flatnonzero(cand_i < first_hit[cand_k])
        if near.size == 0:
            return
        near = near[np.lexsort((near_float[near, 0], cand_i[near], cand_k[near]))]
        world, grid = self.world, self.grid
        tested_static: set[tuple[int, int]] = set()
        request = fcl.DistanceRequest()
        for c in near:
            k, i = int(cand_k[c]), int(cand_i[c])
            if i >= first_hit[k]:
                continue
            j = int(world.part_obstacle[cand_p[c]])
            threshold = near_float[c, 1] + CONTACT_TOLERANCE
            if world.is_static[j]:
                if (k, i) in tested_static:
                    continue
                tested_static.add((k, i))
                corners = footprint_corners(self.poses[k, i : i + 2], self.length, self.width).reshape(8, 2)
                hit_obstacle = self._static_query(corners, threshold)
            else:
                # Per-time-step placement: the obstacle at its pose at t_i; the ego sweep is the relative sweep
                # (corners in the obstacle frame at t_i and t_i+1) mapped back to the world with the t_i pose.
                pose0 = grid.poses[j, i]
                c0, s0 = math.cos(pose0[2]), math.sin(pose0[2])
                q = near_float[c, 2:].reshape(8, 2)
                ego = _ego_sweep_object(q @ np.array([[c0, s0], [-s0, c0]]) + pose0[:2])
                placement = _transform(pose0)
                hit_obstacle = None
                for obj in world._fcl_parts[j]:
                    obj.setTransform(placement)
                    if fcl.distance(ego, obj, request, fcl.DistanceResult()) <= threshold:
                        hit_obstacle = j
                        break
            if hit_obstacle is not None:
                first_hit[k] = i
                owner[k] = hit_obstacle

    def _static_query(self, points: np.ndarray, threshold: float) -> int | None:
        """Nearest active static obstacle within ``threshold`` [m] of the sweep of ``points``, via the manager."""
        world = self.world
        ego = _ego_sweep_object(points)
        best: list[Any] = [math.inf, None]
        active = self.active_obstacle
        request = fcl.DistanceRequest()

        def callback(o1: fcl.CollisionObject, o2: fcl.CollisionObject, _data: Any) -> tuple[bool, float]:
            result = fcl.DistanceResult()
            distance = fcl.distance(o1, o2, request, result)
            owner = world._geometry_owner.get(id(result.o1))
            if owner is None:
                owner = world._geometry_owner.get(id(result.o2))
            if owner is None or not active[owner]:
                return False, best[0]
            if distance < best[0]:
                best[0], best[1] = distance, owner
            return best[0] <= threshold, best[0]  # stop early once within the threshold

        world._static_manager.distance(ego, fcl.DistanceData(), callback)
        return best[1] if best[0] <= threshold else None

    def _confirm_off_road(self, road_int: np.ndarray, road_float: np.ndarray, first_off: np.ndarray) -> None:
        """FCL distance of the near sweeps (rows k, i / gap, margin) to the road's wall mesh, in time order per
        trajectory, before each trajectory's first off-road interval found so far (``first_off`` in place)."""
        cand_k, cand_i = road_int.T
        near = np.flatnonzero(cand_i < first_off[cand_k])
        if near.size == 0:
            return
        near = near[np.lexsort((road_float[near, 0], cand_i[near], cand_k[near]))]
        walls = self.world._road_walls
        request = fcl.DistanceRequest()
        tested: set[tuple[int, int]] = set()
        for c in near:
            k, i = int(cand_k[c]), int(cand_i[c])
            if (k, i) in tested or i >= first_off[k]:
                continue
            tested.add((k, i))
            corners = footprint_corners(self.poses[k, i : i + 2], self.length, self.width).reshape(8, 2)
            ego = _ego_sweep_object(corners)
            if fcl.distance(ego, walls, request, fcl.DistanceResult()) <= road_float[c, 1] + CONTACT_TOLERANCE:
                first_off[k] = i


__all__ = [
    "CONTACT_TOLERANCE",
    "DEFAULT_CLEARANCE_HORIZON",
    "CollisionInputError",
    "CollisionReport",
    "CollisionWorld",
    "check_trajectories",
    "footprint_corners",
]
