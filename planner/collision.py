"""Space-time collision checking of batches of ego trajectories against static and moving obstacles.

This is the only module of the project that imports ``fcl``.  Units: m, s, rad.

What is checked
---------------
``check_trajectories(scenario_or_world, t, poses)`` takes K ego trajectories sampled at common times ``t`` (T,)
and ``poses`` (K, T, 3) = x [m], y [m], psi [rad] of the ego reference point.  The ego footprint is the
``length`` x ``width`` rectangle centred on the reference point and aligned with psi (the CommonRoad
obstacle-shape convention).  Obstacles are rectangles, circles (exact discs: FCL cylinders) and polygons
(non-convex ones are cut into convex pieces), static or moving (scenarios.model semantics: linear interpolation
between states, absent before the first and after the last state unless ``hold_last``).

Motion between samples (what "nothing slips through" is proven for)
--------------------------------------------------------------------
In each interval [t_i, t_i+1] the ego heading changes linearly by ``dpsi`` = the shortest signed angle from
psi_i to psi_i+1 (|dpsi| <= pi), and the reference point moves at constant speed either along the chord or
along the circular arc from c_i to c_i+1 that turns by ``dpsi`` (constant speed and yaw rate, CTRV).  Any
reference path whose acceleration in normalised time s = (t - t_i) / dt is at most ``ell * |dpsi|`` is covered.
Obstacles move exactly as their states say (piecewise linear, kinks included).

The sweep and its margin
------------------------
For a pair (ego interval, obstacle) the ego footprint is expressed in the obstacle's local frame at both ends of
the interval (eight corners Q0, Q1; for static obstacles this is the world frame).  Every corner q_v(s) of the
relative footprint deviates from the linear interpolation of its end points, which lies in conv(Q0 u Q1), by
at most max|q_v''| / 8 (the linear-interpolation error bound), and the relative footprint is the convex hull
of its corners, so it lies inside ``conv(Q0 u Q1) (+) disc(margin)`` with

    margin = (A + 2 |dphi| W1 + dphi^2 W0) / 8  +  e_pos + e_psi W0                    [m]

    A   = ell |dpsi| + d dpsi^2           ego corner acceleration bound (d = ego half-diagonal,
                                          ell = arc length = chord * (|dpsi|/2) / sin(|dpsi|/2))
    W1  = ell + d |dpsi| + |do|           bound of |d/ds (corner - obstacle origin)|  (|do| = obstacle travel)
    W0  = max_v (|w_v(0)| + |w_v(1)|)/2 + W1/2    bound of |corner - obstacle origin| over the interval
    dphi                                  obstacle heading change in the interval
    e_pos, e_psi                          largest deviation of the obstacle's true (kinked) pose from the chord of
                                          its poses at t_i and t_i+1, at its state times inside the interval

For a static obstacle dphi = |do| = e = 0 and the margin is the ego's own: ``(ell |dpsi| + d dpsi^2) / 8``
(for a 4.5 x 1.8 m car turning 0.05 rad per step over a 1 m chord: 0.0067 m).  A pair collides when the
distance between conv(Q0 u Q1) and the obstacle is <= margin + CONTACT_TOLERANCE =: threshold.

What decides (pre-filter, numpy SAT or FCL)
-------------------------------------------
Only pairs whose world AABBs overlap (the ego sweep's inflated by the ego margin + CONTACT_TOLERANCE, the
obstacle part's over the interval) are examined; the others are farther apart than that at every time of the
interval.  A moving part's interval box is the union of its world AABBs at t_i and t_i+1, grown by
``reach * dphi^2 / 8`` (the deviation of a vertex at distance <= reach from its chord under the linear pose
interpolation) and by the kinks (``e_pos + reach * min(e_psi, 2)``).  For an examined pair, in this order:

* the 2-axis pre-filter (the part's local x and y axes, or a road segment's normal and direction; a lower
  bound of the SAT gap): separation > threshold -> clear.  It also proves overlaps without the SAT: a corner
  of Q0 or Q1 inside a rectangle part (all rectangles are the box of their pre-filter extents), or, for a road
  segment, a sweep that straddles the segment's line with its whole extent along the segment inside the
  segment, or a segment end inside one of the two footprints -> collision (off road; like the SAT's, these
  tests are exact up to rounding of about 1e-12 m, far below CONTACT_TOLERANCE).  The road pre-filter is
  computed in closed form from the poses (centre . a +- (length |a . u| + width |a . v|) / 2 per footprint).
* otherwise the SAT gap (see Clearance; a lower bound of the distance of the convex sets, and <= 0 exactly
  when they intersect or touch, because its axes contain every edge normal of both):

  * SAT gap > threshold: clear (a proof of separation by more than the threshold);
  * SAT gap <= 0: collision (the relative sweep and the obstacle part intersect, so their distance 0 is within
    the threshold; rounding of the gap, about 1e-12 m, is far below CONTACT_TOLERANCE);
  * 0 < SAT gap <= threshold (near contact, where the SAT gap may underestimate a vertex-vertex distance): FCL
    decides with ``fcl.distance(...) <= threshold`` -- static obstacles through the world's broadphase
    manager (built once per world), moving ones placed at their t_i pose with the relative sweep mapped back,
    the road through its wall mesh.

The deciding SAT uses, on the ego side, the 4 footprint edge normals and only the 8 of the 16 corner-to-corner
bridges that can be edges of conv(Q0 u Q1): a bridge q0[a] -> q1[b] is a hull edge only if its outward normal
lies in the normal cones of corner a of Q0 and corner b of Q1; Q1 is Q0 turned by the relative rotation theta
with its corners in the same order, so the cones overlap (in their interiors) only for b = a - kk (mod 4),
kk in {floor(theta / 90 deg), floor(theta / 90 deg) + 1}; a hull edge whose normal is on a cone's boundary is
parallel to a footprint edge, whose normal is an axis anyway.  On the part side it uses the part's edge
normals without antiparallel duplicates (2 for a rectangle, 1 for a segment); for rectangles and road segments
these are pre-filter axes, so the deciding gap is max(pre-filter separation, separation along the ego axes).
The SAT gap that ranks owners and enters ``min_clearance`` uses all 16 bridges (see Clearance).

Conservativeness, precisely: a reported collision in an interval means that some point x of conv(Q0 u Q1) is
within ``margin + CONTACT_TOLERANCE`` of the obstacle.  Write x = (1 - l) a + l b with a in the start and b in
the end footprint (a = c0 + R0 u, b = c1 + R1 u'); the footprint at s = l contains y = c(l) + R(l)((1 - l) u +
l u'), and |x - y| <= |chord error of the centre| + 2 l (1 - l) |dpsi_rel| d <= margin + d |dpsi_rel| / 2,
where dpsi_rel = dpsi - dphi is the relative rotation.  So a false alarm happens only when the true distance in
that interval is at most

    false_alarm_bound = 2 margin + d |dpsi_rel| / 2 + CONTACT_TOLERANCE                  [m]

(``CollisionReport.false_alarm_bound`` holds the per-trajectory largest value over the pairs examined; for pure
translation it is just ``CONTACT_TOLERANCE``: the swept area of a translating convex shape is exactly the hull
of its end shapes).  In addition, an obstacle counts in a whole interval when it is present at any time in it
(an obstacle that appears or vanishes inside an interval is treated as present, held at its first or last pose,
for the whole interval).  Collisions are never missed under the motion model above.

Clearance
---------
``min_clearance`` is a signed **lower bound** of the true continuous-time clearance
(``clearance_is_lower_bound`` is always True): min over intervals and obstacle parts of a pair value

    value = max(SAT gap - margin, pre-filter separation - margin, AABB separation)

where the SAT gap is the largest separation of conv(Q0 u Q1) and the obstacle along the edge normals of both,
all 16 corner-to-corner bridge directions of Q0 and Q1 (only 8 can be hull edges, but the others often bound
the distance better) and (for circles) the centre-to-corner directions, the pre-filter
separation that along the part's two pre-filter axes, and the AABB separation that of the world AABBs of the
inflated ego sweep and the part over the interval (each a lower bound of the distance).  The SAT term equals
the Euclidean distance for discs and whenever the closest features are a vertex and an edge; for vertex-vertex
contacts it underestimates.  Negative values mean collision: then its magnitude is the penetration depth of the
inflated sweep (an over-estimate of the true depth).  Values are capped at ``clearance_horizon`` (pairs farther
away are not examined): ``clearance_horizon`` means "at least this".  The minimum is exact for this definition
but computed lazily: the 16-bridge SAT runs only on pairs whose cheaper bounds (the pre-filter, the AABB
separation and, where the decision computed it, the 8-bridge gap, which is never larger) are below the minimum
found so far.  For a colliding trajectory ``min_clearance`` (<= 0) covers the intervals up to its first
collision only.

Drivable area
-------------
``off_road[k]`` is True when the swept footprint (inflated by the ego margin) touches the boundary of the
drivable area (exterior or hole rings, each segment a two-vertex part of a pseudo obstacle: decided like an
obstacle part above, near contact -> FCL distance against a wall mesh of the boundary) or the first reference
point is outside it (``shapely.contains_xy``).  Because consecutive sweeps overlap, a trajectory that starts
inside and never touches the boundary stays inside.  Conversely, when the reference point at sample s is
outside (start inside), some sweep before s touches the boundary, so road pairs after interval s - 1 are not
examined (they cannot be the first).  ``first_off_road_time`` is t_i of the first such interval (t[0] for a
start outside).

Times
-----
``t_offset`` (default 0) is the absolute time of ``t[0]``: obstacles are taken at ``t_offset + t`` and all
reported times are absolute, so a caller can check only the part of a motion after a known-clear prefix.

Speed
-----
Everything is numpy over index pairs (no dense (K*T, P) arrays but for small calls): a hierarchical AABB broad
phase (whole trajectories against the parts' total boxes, then time chunks of ``_CHUNK`` intervals, then
intervals, with ``np.take`` gathers on flat component-major arrays; absent obstacles have empty boxes; up to
``_DENSE_BROAD_PHASE`` trajectory-interval-part triples one dense test, for fewer numpy calls), then rounds of
``_FIRST_WINDOW`` intervals from each trajectory's first candidate pair: relative corners (straight from the
poses: the ego centre in the obstacle frame and the relative heading), margins and the pre-filter, then the
deciding SAT, only for the pairs up to each trajectory's first collision (its interval included, for the owner
and the clearance) or before its first off-road interval.  Road pairs get no corners unless the SAT needs them.
FCL runs only on the near-contact pairs before each trajectory's first collision, in (trajectory, time) order,
stopping at the first hit.  Pairs within the clearance horizon but not within contact reach matter only for
``min_clearance`` and are examined lazily (nearest first).  The obstacle side (poses, presence, kinks, part
boxes, broad-phase boxes per horizon) is cached per time grid.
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

CONTACT_TOLERANCE = 1e-5
"""Added to every sweep margin, [m]: absorbs FCL's GJK tolerance (about 1e-6 m) and rounding, so that a
grazing contact is reported as a collision rather than missed."""

DEFAULT_CLEARANCE_HORIZON = 2.0
"""Default cap of ``min_clearance``, [m]; obstacle pairs farther apart than this are not measured."""

EGO_HALF_HEIGHT = 1.0  # [m], z half-extent of the ego prism: strictly more than the obstacles' so that 3D = 2D
OBSTACLE_HALF_HEIGHT = 0.5  # [m]
_FIRST_WINDOW = 6  # sample intervals of the first SAT round (from each trajectory's first near pair)
_CHUNK = 6  # sample intervals per time chunk of the broad phase
_DENSE_BROAD_PHASE = 60_000  # trajectories x intervals x parts up to which the broad phase is one dense test
MAX_CONVEX_PART_VERTICES = 8  # convex polygons with more vertices are cut into triangles (keeps SAT arrays small)
_ROAD = -1  # obstacle index of the road-boundary pseudo obstacle


class CollisionInputError(ValueError):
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
        Largest sweep inflation of the pairs examined for each trajectory.
    false_alarm_bound : (K,) float ndarray, [m]
        A reported collision means the true footprint came within this distance of the obstacle (see above).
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


def _unit_axes(ax: np.ndarray, ay: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalise separating-axis candidates in place; a degenerate (zero-length) axis becomes (1, 0)."""
    norm = np.hypot(ax, ay)
    degenerate = norm < 1e-12
    norm[degenerate] = 1.0
    ax /= norm
    ay /= norm
    ax[degenerate] = 1.0
    return ax, ay


def _wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Map angles [rad] to (-pi, pi]."""
    return np.pi - np.mod(np.pi - angle, 2.0 * np.pi)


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


class _LazyCorners:
    """``corners[index]`` = :func:`footprint_corners` of ``poses[index]``, computed when asked for."""

    def __init__(self, poses: np.ndarray, length: float, width: float) -> None:
        self.poses, self.length, self.width = poses, length, width

    def __getitem__(self, index: Any) -> np.ndarray:
        return footprint_corners(self.poses[index], self.length, self.width)


def _sample_boxes(poses: np.ndarray, cos_psi: np.ndarray, sin_psi: np.ndarray, length: float, width: float
                  ) -> np.ndarray:
    """World AABB (xmin, ymin, xmax, ymax) of the footprint at each pose (..., 3) -> (4, ...), [m]: centre +-
    the half extents (|cos| l + |sin| w, |sin| l + |cos| w) / 2, widened by 1e-12 relative (rounding)."""
    hx = 0.5 * (length * np.abs(cos_psi) + width * np.abs(sin_psi))
    hy = 0.5 * (length * np.abs(sin_psi) + width * np.abs(cos_psi))
    slack = 1e-12 * (1.0 + float(np.abs(poses[..., :2]).max(initial=0.0)) * 2.0 + length + width)
    boxes = np.empty((4, *poses.shape[:-1]))  # component-major
    boxes[0] = poses[..., 0] - hx - slack
    boxes[1] = poses[..., 1] - hy - slack
    boxes[2] = poses[..., 0] + hx + slack
    boxes[3] = poses[..., 1] + hy + slack
    return boxes


def _convex_hull_ccw(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (Andrew's monotone chain) of a few points (N, 2); used only for FCL shapes."""
    pts = sorted(map(tuple, np.round(points, 12)))
    if len(pts) <= 2:
        return np.array(pts)

    def half_chain(sequence: Iterable[tuple[float, float]]) -> list[tuple[float, float]]:
        chain: list[tuple[float, float]] = []
        for p in sequence:
            while len(chain) >= 2 and (
                (chain[-1][0] - chain[-2][0]) * (p[1] - chain[-2][1])
                - (chain[-1][1] - chain[-2][1]) * (p[0] - chain[-2][0])
            ) <= 0.0:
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
    is_convex = not polygon.interiors and abs(polygon.convex_hull.area - polygon.area) <= 1e-12 * max(
        polygon.area, 1.0
    )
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
    part_total_boxes: np.ndarray  # (P, 4) union over the present intervals
    derived: dict = field(default_factory=dict)  # broad-phase boxes per clearance horizon (_Checker._part_boxes)


class CollisionWorld:
    """The obstacle side of the check, built once per scenario.

    Static obstacles live in an FCL ``DynamicAABBTreeCollisionManager`` at their world pose; moving obstacles
    are FCL objects in their local frame that are placed at their pose for each time step they are tested at.
    Each obstacle is also held as convex parts (vertices in the obstacle's local frame, radius > 0 for discs)
    for the numpy broad phase and the SAT gap.

    Parameters
    ----------
    obstacles : sequence of scenarios.model.Obstacle
    road_geometry : shapely Polygon or MultiPolygon, optional
        The drivable area; None means no road constraint.
    vehicle_size : (length, width), [m], optional
        The ego footprint used when a call does not give one.
    """

    def __init__(self, obstacles: Sequence[Any] = (), road_geometry: Any = None,
                 vehicle_size: tuple[float, float] | None = None) -> None:
        self.vehicle_size = None if vehicle_size is None else (float(vehicle_size[0]), float(vehicle_size[1]))
        self.obstacles = tuple(obstacles)
        self.ids: tuple[str, ...] = tuple(o.id for o in self.obstacles)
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
        self.part_reach = np.array(
            [float(np.max(np.hypot(*v.T))) + r for v, r in zip(part_vertices, part_radius, strict=True)]
        ) if part_vertices else np.zeros(0)
        # Vertices by part count, (P, count, 2), rows of other counts zero: the SAT gathers them by part index.
        self._vertices_by_count = {
            int(n): np.array([v if len(v) == n else np.zeros((n, 2)) for v in part_vertices])
            for n in np.unique(self.part_count)
        }
        # Unit edge normals of each part, antiparallel duplicates dropped (a rectangle keeps 2, a road segment 1:
        # the SAT separation along -n equals that along n), by part count, (2, P, count): x and y components;
        # rows with fewer distinct normals repeat their first one.  ``part_axes`` is the number kept.
        self._normals_by_count = {}
        self.part_axes = np.zeros(len(part_vertices), dtype=np.int64)
        for n, vertices in self._vertices_by_count.items():
            edges = np.roll(vertices, -1, axis=1) - vertices
            length = np.hypot(edges[..., 0], edges[..., 1])
            length[length < 1e-12] = 1.0
            normals = np.stack([-edges[..., 1], edges[..., 0]], axis=-1) / length[..., None]  # (P, n, 2)
            for p in np.flatnonzero(self.part_count == n) if n >= 2 else ():
                kept: list[np.ndarray] = []
                for normal in normals[p]:
                    if not any(abs(normal[0] * m[1] - normal[1] * m[0]) <= 1e-15 and normal @ m < 0.0
                               for m in kept):
                        kept.append(normal)
                normals[p] = kept + [kept[0]] * (n - len(kept))
                self.part_axes[p] = len(kept)
            self._normals_by_count[n] = normals.transpose(2, 0, 1).copy()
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
        self._grid_cache: OrderedDict[bytes, _TimeGridCache] = OrderedDict()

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

    def time_grid(self, t: np.ndarray) -> _TimeGridCache:
        """Obstacle poses, presence, kink deviations and part AABBs on the grid ``t`` (cached, LRU of 64)."""
        key = t.tobytes()
        cached = self._grid_cache.get(key)
        if cached is not None:
            self._grid_cache.move_to_end(key)
            return cached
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
        part_total = np.zeros((len(self.part_vertices), 4))
        for p, vertices in enumerate(self.part_vertices):
            j = self.part_obstacle[p]
            if j == _ROAD or self.is_static[j]:
                pose = np.zeros(3) if j == _ROAD else poses[j, 0]
                c, s = math.cos(pose[2]), math.sin(pose[2])
                world = vertices @ np.array([[c, s], [-s, c]]) + pose[:2]
                r = self.part_radius[p]
                box = np.concatenate([world.min(axis=0) - r, world.max(axis=0) + r])
                part_boxes[p] = box
                part_total[p] = box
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
            grow = (self.part_radius[p] + reach_p * dphi**2 / 8.0 + kink_position[j]
                    + reach_p * np.minimum(kink_heading[j], 2.0) + 1e-9 * (1.0 + np.abs(poses[j, 1:, :2]).max(1)))
            part_boxes[p, :, 0] = np.minimum(xmin[:-1], xmin[1:]) - grow
            part_boxes[p, :, 1] = np.minimum(ymin[:-1], ymin[1:]) - grow
            part_boxes[p, :, 2] = np.maximum(xmax[:-1], xmax[1:]) + grow
            part_boxes[p, :, 3] = np.maximum(ymax[:-1], ymax[1:]) + grow
            present = interval_present[j]
            if np.any(present):
                part_total[p, :2] = part_boxes[p, present, :2].min(axis=0)
                part_total[p, 2:] = part_boxes[p, present, 2:].max(axis=0)
            else:  # never present: a box no query can reach
                part_total[p] = (np.inf, np.inf, -np.inf, -np.inf)
        cached = _TimeGridCache(poses, interval_present, kink_position, kink_heading, part_boxes, part_total)
        self._grid_cache[key] = cached
        if len(self._grid_cache) > 64:
            self._grid_cache.popitem(last=False)
        return cached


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
    bad_pose = np.argwhere(~np.isfinite(poses))
    if len(bad_pose):
        k, i, c = bad_pose[0]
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


class _Checker:
    """One call of :func:`check_trajectories` (holds the per-call arrays; not part of the API)."""

    def __init__(self, world: CollisionWorld, t: np.ndarray, grid_t: np.ndarray, poses: np.ndarray,
                 length: float, width: float, excluded: frozenset[str], horizon: float, t_offset: float) -> None:
        self.world, self.t, self.poses = world, t, poses
        self.times = t + t_offset  # absolute sample times, [s] (what the report gives)
        self.length, self.width, self.horizon = length, width, horizon
        self.half_diagonal = 0.5 * math.hypot(length, width)
        self.grid = world.time_grid(grid_t)
        if len(grid_t) != len(t):  # single-sample call: use only the first grid pose
            self.grid = _TimeGridCache(
                self.grid.poses[:, :1].repeat(2, axis=1), self.grid.interval_present[:, :1],
                np.zeros_like(self.grid.kink_position[:, :1]), np.zeros_like(self.grid.kink_heading[:, :1]),
                self.grid.part_boxes[:, :1], self.grid.part_boxes[:, 0],
            )
        self.active_obstacle = np.array([i not in excluded for i in world.ids], dtype=bool)

    def run(self) -> CollisionReport:
        n_traj, n_intervals = self.poses.shape[0], len(self.t) - 1
        world = self.world
        collides = np.zeros(n_traj, dtype=bool)
        first_time = np.full(n_traj, np.nan)
        ids: list[str | None] = [None] * n_traj
        off_road = np.zeros(n_traj, dtype=bool)
        first_off = np.full(n_traj, np.nan)
        if n_traj == 0:
            return CollisionReport(collides, first_time, ids, np.zeros(0), off_road, first_off, np.zeros(0),
                                   np.zeros(0), True, self.horizon)

        # Flat per-sample pose data (np.take gathers), the corners' AABB per sample and corners on demand.
        cos_psi, sin_psi = np.cos(self.poses[..., 2]), np.sin(self.poses[..., 2])
        self._x, self._y = self.poses[..., 0].ravel(), self.poses[..., 1].ravel()
        self._cos, self._sin = cos_psi.ravel(), sin_psi.ravel()
        sample_boxes = _sample_boxes(self.poses, cos_psi, sin_psi, self.length, self.width)  # (4, K, T)
        corners = _LazyCorners(self.poses, self.length, self.width)
        delta = self.poses[:, 1:] - self.poses[:, :-1]
        signed_dpsi = _wrap_angle(delta[..., 2])
        self._signed_dpsi = signed_dpsi.ravel()
        dpsi = np.abs(signed_dpsi)  # (K, T-1)
        chord = np.hypot(delta[..., 0], delta[..., 1])
        half_turn = 0.5 * dpsi
        arc = chord * np.where(half_turn > 1e-9, half_turn / np.maximum(np.sin(half_turn), 1e-300), 1.0)
        ego_accel = arc * dpsi + self.half_diagonal * dpsi**2  # A in the module docstring, [m]
        # Row tables for the gathers of _relative_to_obstacles: per sample x, y, cos, sin (K * T, 4) and per
        # interval arc, |dpsi|, A, signed dpsi (K * (T-1), 4).
        self._sample_table = np.stack([self.poses[..., 0], self.poses[..., 1], cos_psi, sin_psi],
                                      axis=-1).reshape(-1, 4)
        self._interval_table = np.stack([arc, dpsi, ego_accel, signed_dpsi], axis=-1).reshape(-1, 4)
        ego_margin = ego_accel / 8.0
        margin_out = ego_margin.max(axis=1)
        bound_out = (2.0 * ego_margin + 0.5 * self.half_diagonal * dpsi).max(axis=1) + CONTACT_TOLERANCE

        road_limit = None  # last interval whose road pairs can matter, per trajectory
        if world.road_geometry is not None:
            # A centre outside the road at sample s (the start inside) means that the sweep touches the boundary
            # in some interval < s: the road pairs after it are not needed.
            inside = shapely.contains_xy(world.road_geometry, self.poses[..., 0], self.poses[..., 1])  # (K, T)
            start_inside = inside[:, 0]
            road_limit = np.where(inside.all(axis=1), n_intervals - 1, np.argmin(inside, axis=1) - 1)
        k, i, p, sep = self._broad_phase(sample_boxes, ego_margin, road_limit)
        # Pairs within the contact threshold by their AABBs decide collisions; the others (obstacle pairs within
        # the clearance horizon only) matter for the clearance alone and are examined lazily below.
        contact = sep <= 0.0
        far_k, far_i, far_p, far_sep = k[~contact], i[~contact], p[~contact], sep[~contact]
        k, i, p, sep = k[contact], i[contact], p[contact], sep[contact]
        road = world.part_obstacle[p] == _ROAD
        on_obstacle = ~road
        n_pairs = len(k)
        # Relative corners, margins and pre-filter bounds are computed lazily (``has_q``): pairs after a
        # trajectory's first collision (obstacles) or first off-road interval (road) are never needed.
        q = np.empty((n_pairs, 8, 2))
        margin = np.full(n_pairs, np.nan)
        relative_turn = np.full(n_pairs, np.nan)
        lower = np.full(n_pairs, np.nan)  # a lower bound of the SAT gap, [m]
        has_q = np.zeros(n_pairs, dtype=bool)
        certain = np.zeros(n_pairs, dtype=bool)  # overlap proven by the pre-filter (no SAT needed to decide)

        q_ready = np.zeros(n_pairs, dtype=bool)  # q filled (road pairs get it only when the SAT needs it)
        n_samples = self.poses.shape[1]

        def prepare(index: np.ndarray) -> None:
            index = index[~has_q[index]]
            if index.size == 0:
                return
            has_q[index] = True
            on_road = road[index]
            seg, obs = index[on_road], index[~on_road]
            if obs.size:
                q[obs], margin[obs], relative_turn[obs] = self._relative(
                    corners, ego_accel, k[obs], i[obs], p[obs], dpsi, arc)
                lower[obs], certain[obs] = self._prefilter_gap(q[obs], p[obs], want_certain=True)
                q_ready[obs] = True
            if seg.size:
                rows = k[seg] * (n_intervals) + i[seg]
                margin[seg] = np.take(ego_margin, rows)
                relative_turn[seg] = np.take(dpsi, rows)
                lower[seg], certain[seg] = self._road_prefilter(k[seg] * n_samples + i[seg], p[seg])

        def ensure_q(index: np.ndarray) -> None:
            index = index[~q_ready[index]]
            if index.size:
                q[index, :4], q[index, 4:] = corners[k[index], i[index]], corners[k[index], i[index] + 1]
                q_ready[index] = True

        # ---- stage 1: the exact SAT on the pairs the pre-filter cannot separate within the contact threshold,
        # in rounds of ``_FIRST_WINDOW`` intervals from each trajectory's first candidate pair on, each round
        # only on the pairs up to the trajectory's first collision (obstacles; its interval included: its pairs
        # give the owner, the clearance and the margins) or before its first off-road interval (road).
        first_off_i = np.full(n_traj, n_intervals)  # interval of the first off-road sweep (n_intervals: none)
        if world.road_geometry is not None:
            first_off_i[~start_inside] = 0  # reported at t[0]
        gap = np.full(n_pairs, np.inf)
        computed = np.zeros(n_pairs, dtype=bool)
        candidate = np.flatnonzero(~(road & (first_off_i[k] == 0)))
        start = np.full(n_traj, n_intervals)
        np.minimum.at(start, k[candidate], i[candidate])
        rounds = (i[candidate] - start[k[candidate]]) // _FIRST_WINDOW
        order = candidate[np.argsort(rounds, kind="stable")]
        edges = np.searchsorted(np.sort(rounds), np.arange(rounds.max() + 2 if rounds.size else 1))
        first_hit = np.full(n_traj, n_intervals)  # interval of the first collision (n_intervals: none)
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            index = order[lo:hi]
            kk, ii, rr = k[index], i[index], road[index]
            index = index[ii <= np.where(rr, first_off_i[kk] - 1, first_hit[kk])]
            if index.size == 0:
                continue
            prepare(index)
            kk, ii, rr = k[index], i[index], road[index]
            live = ii < np.where(rr, first_off_i[kk], first_hit[kk])
            sure = index[live & certain[index]]  # overlaps the pre-filter proved
            todo = index[live & ~certain[index] & (lower[index] <= margin[index] + CONTACT_TOLERANCE)]
            ensure_q(todo)
            gap[todo] = self._sat_decide(q[todo], p[todo], lower[todo])
            computed[todo] = True
            # The SAT is exact for overlap: these pairs touch or intersect.
            overlap = np.concatenate([sure, todo[gap[todo] <= 0.0]])
            on_road = road[overlap]
            np.minimum.at(first_hit, k[overlap[~on_road]], i[overlap[~on_road]])
            np.minimum.at(first_off_i, k[overlap[on_road]], i[overlap[on_road]])
        threshold = margin + CONTACT_TOLERANCE
        near = computed & (gap > 0.0) & (gap <= threshold)  # 0 < SAT gap <= threshold: FCL decides
        owner = np.full(n_traj, -1)
        self._confirm_collisions(np.flatnonzero(near & on_obstacle), k, i, p, gap, margin, q, corners,
                                 first_hit, owner)
        overlapping = (gap <= 0.0) | certain
        sat_hit = overlapping & on_obstacle
        # The obstacle of a collision the SAT decided: the deepest overlapping pair in that interval.
        decided = sat_hit & (i == first_hit[k]) & (owner[k] < 0)
        full_gap = np.full(n_pairs, np.nan)  # the SAT gap with all 16 bridges (see _sat), where computed
        if np.any(decided):
            index = np.flatnonzero(decided)
            full_gap[index] = self._sat_decide(q[index], p[index], lower[index], all_bridges=True)
            index = index[np.lexsort((full_gap[index] - margin[index], k[index]))]
            first_k, at = np.unique(k[index], return_index=True)
            owner[first_k] = world.part_obstacle[p[index[at]]]
        collides[:] = first_hit < n_intervals
        first_time[collides] = self.times[first_hit[collides]]
        for kk in np.flatnonzero(collides):
            ids[kk] = world.ids[owner[kk]]

        if world.road_geometry is not None:
            self._confirm_off_road(np.flatnonzero(near & road), k, i, gap, margin, corners, first_off_i)
            off_road[:] = first_off_i < n_intervals
            first_off[off_road] = self.times[first_off_i[off_road]]

        # ---- clearance: min over the obstacle pairs (up to a colliding trajectory's first collision interval)
        # of the pair's separation bound minus its margin; the bound is the largest of the SAT gap, the
        # pre-filter separation and the AABB separation (each a lower bound of the distance, see the module
        # docstring), and a pair is examined only as far as needed to know that it cannot lower the minimum.
        examined = on_obstacle & (i <= first_hit[k])
        self._update_bounds(margin_out, bound_out, k[examined], margin[examined], relative_turn[examined])
        clearance = np.full(n_traj, self.horizon)
        lower_value = np.maximum(lower - margin, sep)
        # The decision's SAT gap (8 bridges) is a lower bound of the full one: with it the pair's value is
        # bounded from below, and the full SAT runs only where that bound could lower the minimum.
        done = examined & ~np.isnan(full_gap)
        np.minimum.at(clearance, k[done], np.maximum(full_gap[done] - margin[done], lower_value[done]))
        bound = np.where(computed, np.maximum(gap - margin, lower_value), lower_value)
        self._lower_minimum(clearance, k, p, q, margin, bound, examined & ~done, lower)
        far = np.flatnonzero((far_i <= first_hit[far_k]) & (far_sep < clearance[far_k]))
        if far.size:
            # The nearest far pair of each trajectory by its AABB first, then the others that may lower the min.
            order = far[np.lexsort((far_sep[far], far_k[far]))]
            firsts = np.zeros(len(far_k), dtype=bool)
            firsts[order[np.unique(far_k[order], return_index=True)[1]]] = True
            for subset in (firsts, ~firsts):
                sel = np.zeros(len(far_k), dtype=bool)
                sel[far] = True
                sel &= subset & (far_sep < clearance[far_k])
                if not np.any(sel):
                    continue
                fk, fi, fp = far_k[sel], far_i[sel], far_p[sel]
                fq, f_margin, f_turn = self._relative(corners, ego_accel, fk, fi, fp, dpsi, arc)
                self._update_bounds(margin_out, bound_out, fk, f_margin, f_turn)
                f_prefilter = self._prefilter_gap(fq, fp)
                f_lower = np.maximum(f_prefilter - f_margin, far_sep[sel])
                self._lower_minimum(clearance, fk, fp, fq, f_margin, f_lower, np.ones(len(fk), dtype=bool),
                                    f_prefilter)
        clearance = np.minimum(clearance, self.horizon)
        clearance[collides] = np.minimum(clearance[collides], 0.0)
        return CollisionReport(collides, first_time, ids, clearance, off_road, first_off, margin_out,
                               bound_out, True, self.horizon)

    def _update_bounds(self, margin_out: np.ndarray, bound_out: np.ndarray, k: np.ndarray, margin: np.ndarray,
                       relative_turn: np.ndarray) -> None:
        """Per-trajectory largest margin and false-alarm bound over the examined pairs (in place)."""
        np.maximum.at(margin_out, k, margin)
        np.maximum.at(bound_out, k, 2.0 * margin + 0.5 * self.half_diagonal * relative_turn + CONTACT_TOLERANCE)

    def _lower_minimum(self, clearance: np.ndarray, k: np.ndarray, p: np.ndarray, q: np.ndarray,
                       margin: np.ndarray, lower_value: np.ndarray, pending: np.ndarray,
                       prefilter: np.ndarray) -> None:
        """Lower ``clearance`` (K,) in place by the pending pairs whose lower bound ``lower_value`` is below it:
        the SAT runs first on each trajectory's most promising pair, then on what can still lower the minimum."""
        for pass_ in range(2):
            todo = np.flatnonzero(pending & (lower_value < clearance[k]))
            if todo.size == 0:
                break
            if pass_ == 0:
                todo = todo[np.lexsort((lower_value[todo], k[todo]))]
                todo = todo[np.unique(k[todo], return_index=True)[1]]
            gap = self._sat_decide(q[todo], p[todo], prefilter[todo], all_bridges=True)
            pending[todo] = False
            np.minimum.at(clearance, k[todo], np.maximum(gap - margin[todo], lower_value[todo]))

    def _part_boxes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Broad-phase boxes of the parts, grown by the clearance horizon (obstacle parts only; the road needs
        no clearance), empty (+inf, -inf) where the obstacle is absent or inactive, as lists of the 4 components
        (xmin, ymin, xmax, ymax): per interval (P * C * _CHUNK,) flat, per time chunk of ``_CHUNK`` intervals (P, C)
        and over all intervals (P,).  Cached on the grid."""
        grid, world = self.grid, self.world
        key = (self.horizon, self.active_obstacle.tobytes())
        cached = grid.derived.get(key)
        if cached is not None:
            return cached
        part_obstacle = world.part_obstacle
        is_obstacle = part_obstacle >= 0
        grow = np.where(is_obstacle, self.horizon, 0.0)
        boxes = grid.part_boxes + grow[:, None, None] * np.array([-1.0, -1.0, 1.0, 1.0])
        present = np.ones(boxes.shape[:2], dtype=bool)
        present[is_obstacle] = (grid.interval_present[part_obstacle[is_obstacle]]
                                & self.active_obstacle[part_obstacle[is_obstacle], None])
        boxes[~present] = (np.inf, np.inf, -np.inf, -np.inf)
        n_intervals = boxes.shape[1]
        n_chunks = -(-n_intervals // _CHUNK)
        padded = np.concatenate([boxes, np.repeat(boxes[:, -1:], n_chunks * _CHUNK - n_intervals, axis=1)], 1)
        padded = padded.reshape(len(boxes), n_chunks, _CHUNK, 4)
        chunks = np.concatenate([padded[..., :2].min(axis=2), padded[..., 2:].max(axis=2)], axis=-1)
        totals = np.concatenate([chunks[..., :2].min(axis=1), chunks[..., 2:].max(axis=1)], axis=-1)
        # Component-major (4, P, ...), flattened per component for np.take.
        # Per interval padded with empty boxes to whole chunks: rows (part * C + chunk) * _CHUNK + step.
        empty = np.broadcast_to(np.array([np.inf, np.inf, -np.inf, -np.inf]),
                                (len(boxes), n_chunks * _CHUNK - n_intervals, 4))
        boxes = np.concatenate([boxes, empty], axis=1)
        cached = grid.derived[key] = (
            [np.ascontiguousarray(boxes[..., c]).ravel() for c in range(4)],
            [np.ascontiguousarray(chunks[..., c]) for c in range(4)],
            [np.ascontiguousarray(totals[..., c]) for c in range(4)])
        if len(grid.derived) > 8:
            grid.derived.pop(next(iter(grid.derived)))
        return cached

    def _dense_broad_phase(self, sweep: np.ndarray, road_limit: np.ndarray | None
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_broad_phase` for small calls: one dense (K, T-1, P) test of the inflated sweep boxes
        ``sweep`` (4, K, T-1) against the parts' interval boxes (fewer numpy calls than the hierarchy)."""
        part_obstacle = self.world.part_obstacle
        n_traj, n_intervals = sweep.shape[1:]
        boxes = self._part_boxes()[0]
        n_parts = len(part_obstacle)
        box = [b.reshape(n_parts, -1)[:, :n_intervals].T for b in boxes]  # (T-1, P) each
        hit = (sweep[0][..., None] <= box[2]) & (sweep[2][..., None] >= box[0])
        hit &= (sweep[1][..., None] <= box[3]) & (sweep[3][..., None] >= box[1])
        if road_limit is not None:
            late = np.arange(n_intervals)[None, :, None] > road_limit[:, None, None]
            hit &= ~(late & (part_obstacle == _ROAD))
        k, i, p = np.nonzero(hit)
        s = [x[k, i] for x in sweep]
        b = [x[i, p] for x in box]
        grow = np.where(part_obstacle >= 0, self.horizon, 0.0)[p]
        sep = np.maximum(np.maximum(b[0] - s[2], s[0] - b[2]), np.maximum(b[1] - s[3], s[1] - b[3])) + grow
        return k, i, p, sep

    def _broad_phase(self, sample_boxes: np.ndarray, ego_margin: np.ndarray, road_limit: np.ndarray | None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Candidate (trajectory, interval, part) triples whose AABBs overlap: the ego sweep AABB inflated by
        the contact threshold against the part's interval AABB inflated by the clearance horizon (obstacle
        parts only: the road needs no clearance), and their AABB separation [m] (<= 0: within contact reach;
        a lower bound of the true distance of the ego and the part over the interval).  Hierarchical: whole
        trajectories against the parts' total boxes, then time chunks of ``_CHUNK`` intervals, then intervals."""
        world = self.world
        part_obstacle = world.part_obstacle
        n_parts = len(part_obstacle)
        empty = np.zeros(0, dtype=np.int64)
        if n_parts == 0:
            return empty, empty, empty, np.zeros(0)
        is_obstacle = part_obstacle >= 0
        grow = np.where(is_obstacle, self.horizon, 0.0)
        reach = ego_margin + CONTACT_TOLERANCE  # (K, T-1)
        n_traj, n_intervals = reach.shape
        sb = sample_boxes  # (4, K, T)
        # Inflated interval sweep boxes, component-major (4, K, T-1).
        sweep = np.concatenate([np.minimum(sb[:2, :, :-1], sb[:2, :, 1:]) - reach,
                                np.maximum(sb[2:, :, :-1], sb[2:, :, 1:]) + reach])
        n_chunks = -(-n_intervals // _CHUNK)
        if n_traj * n_intervals * n_parts <= _DENSE_BROAD_PHASE:
            return self._dense_broad_phase(sweep, road_limit)
        pad = n_chunks * _CHUNK - n_intervals
        padded = np.concatenate([sweep, np.repeat(sweep[..., -1:], pad, axis=-1)], axis=-1).reshape(
            4, n_traj, n_chunks, _CHUNK)
        low, high = padded[:2, ..., 0], padded[2:, ..., 0]
        for step in range(1, _CHUNK):  # elementwise over the chunk (faster than a reduction of 6)
            low, high = np.minimum(low, padded[:2, ..., step]), np.maximum(high, padded[2:, ..., step])
        chunk_sweep = np.concatenate([low, high])  # (4, K, C)
        traj = np.concatenate([chunk_sweep[:2].min(axis=-1), chunk_sweep[2:].max(axis=-1)])  # (4, K)
        boxes, chunk_boxes, totals = self._part_boxes()
        overlap = (
            (traj[0][:, None] <= totals[2]) & (traj[2][:, None] >= totals[0])
            & (traj[1][:, None] <= totals[3]) & (traj[3][:, None] >= totals[1])
        )
        pair_k, pair_p = np.nonzero(overlap)  # (trajectory, part)
        if pair_k.size == 0:
            return empty, empty, empty, np.zeros(0)
        # Time chunks of the overlapping (trajectory, part) pairs (np.take rows: much faster than
        # multi-index gathers).
        cs = [np.take(chunk_sweep[c], pair_k, axis=0) for c in range(4)]  # (n, C) each
        pb = [np.take(chunk_boxes[c], pair_p, axis=0) for c in range(4)]
        hit = (cs[0] <= pb[2]) & (cs[2] >= pb[0])
        hit &= (cs[1] <= pb[3]) & (cs[3] >= pb[1])
        if road_limit is not None:  # road pairs only up to each trajectory's road limit
            on_road = part_obstacle[pair_p] == _ROAD
            hit[on_road] &= np.arange(n_chunks) * _CHUNK <= road_limit[pair_k[on_road], None]
        which, chunk = np.nonzero(hit)
        ck, cp = pair_k[which], pair_p[which]
        # Intervals of the overlapping chunks (the padding beyond the last interval repeats it: dropped).
        steps = np.arange(_CHUNK)
        interval = chunk[:, None] * _CHUNK + steps  # (m, _CHUNK); the padding has empty part boxes
        rows = (ck * n_chunks + chunk)[:, None] * _CHUNK + steps
        part_rows = (cp * n_chunks + chunk)[:, None] * _CHUNK + steps
        ss = [np.take(padded[c], rows) for c in range(4)]  # padded[c] is (K, C, _CHUNK): take on the flat index
        pb = [np.take(boxes[c], part_rows) for c in range(4)]
        hit = (ss[0] <= pb[2]) & (ss[2] >= pb[0])
        hit &= (ss[1] <= pb[3]) & (ss[3] >= pb[1])
        if road_limit is not None:
            on_road = part_obstacle[cp] == _ROAD
            hit[on_road] &= interval[on_road] <= road_limit[ck[on_road], None]
        which, step = np.nonzero(hit)
        k, i, p = ck[which], interval[which, step], cp[which]
        # AABB separation (<= 0: overlapping) of the inflated sweep box and the part's (ungrown) box, [m]
        s = [x[which, step] for x in ss]
        box = [x[which, step] for x in pb]
        sep = np.maximum(np.maximum(box[0] - s[2], s[0] - box[2]),
                         np.maximum(box[1] - s[3], s[1] - box[3])) + grow[p]
        return k, i, p, sep

    def _relative(self, corners: np.ndarray, ego_accel: np.ndarray, k: np.ndarray, i: np.ndarray,
                  p: np.ndarray, dpsi: np.ndarray, arc: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Relative corners Q (n, 8, 2) [m] of each candidate in its obstacle's frame (start then end), the
        margin of the relative sweep [m] and |dpsi_rel| [rad]."""
        n = len(k)
        road = self.world.part_obstacle[p] == _ROAD
        if not np.any(road):
            return self._relative_to_obstacles(corners, ego_accel, k, i, p, dpsi, arc)
        # Road segments live in the world frame: the relative sweep is the ego's own.
        q = np.empty((n, 8, 2))
        margin = np.empty(n)
        relative_turn = np.empty(n)
        kr, ir = k[road], i[road]
        q[road, :4], q[road, 4:] = corners[kr, ir], corners[kr, ir + 1]
        margin[road] = ego_accel[kr, ir] / 8.0
        relative_turn[road] = dpsi[kr, ir]
        rest = ~road
        if np.any(rest):
            q[rest], margin[rest], relative_turn[rest] = self._relative_to_obstacles(
                corners, ego_accel, k[rest], i[rest], p[rest], dpsi, arc)
        return q, margin, relative_turn

    def _relative_to_obstacles(self, corners: Any, ego_accel: np.ndarray, k: np.ndarray, i: np.ndarray,
                               p: np.ndarray, dpsi: np.ndarray, arc: np.ndarray
                               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_relative` for obstacle parts (no road segments): the corners come straight from the poses
        (the ego centre in the obstacle frame plus the footprint turned by the relative heading), gathered
        from flat arrays."""
        world, grid = self.world, self.grid
        n = len(k)
        if n == 0:
            return np.zeros((0, 8, 2)), np.zeros(0), np.zeros(0)
        tables = grid.derived.get("tables")
        if tables is None:
            poses = grid.poses
            tables = grid.derived["tables"] = (
                np.stack([poses[..., 0], poses[..., 1], poses[..., 2], np.cos(poses[..., 2]),
                          np.sin(poses[..., 2])], axis=-1).reshape(-1, 5),  # (N * T, 5)
                np.stack([grid.kink_position, grid.kink_heading], axis=-1).reshape(-1, 2))  # (N * (T-1), 2)
        obs_table, kink_table = tables
        n_samples = self.poses.shape[1]
        j = world.part_obstacle[p]
        ends = np.arange(2)
        ego = np.take(self._sample_table, (k * n_samples + i)[:, None] + ends, axis=0)  # (n, 2, 4): x y cos sin
        obs = np.take(obs_table, (j * n_samples + i)[:, None] + ends, axis=0)  # (n, 2, 5): x y psi cos sin
        per_interval = np.take(self._interval_table, k * (n_samples - 1) + i, axis=0)  # (n, 4)
        kink = np.take(kink_table, j * (n_samples - 1) + i, axis=0)  # (n, 2)
        dx, dy = ego[..., 0] - obs[..., 0], ego[..., 1] - obs[..., 1]  # (n, 2): start, end
        c, s, oc, os_ = ego[..., 2], ego[..., 3], obs[..., 3], obs[..., 4]
        x, y = oc * dx + os_ * dy, oc * dy - os_ * dx  # ego centre in the obstacle frame
        cr, sr = c * oc + s * os_, s * oc - c * os_  # cos, sin of the relative heading
        half_l, half_w = 0.5 * self.length, 0.5 * self.width
        a, b, e, f = half_l * cr, half_w * sr, half_l * sr, half_w * cr
        q = np.empty((n, 8, 2))
        q4 = q.reshape(n, 2, 4, 2)
        q4[:, :, 0, 0], q4[:, :, 0, 1] = x + a - b, y + e + f
        q4[:, :, 1, 0], q4[:, :, 1, 1] = x - a - b, y - e + f
        q4[:, :, 2, 0], q4[:, :, 2, 1] = x - a + b, y - e - f
        q4[:, :, 3, 0], q4[:, :, 3, 1] = x + a + b, y + e - f
        # Margin of the relative sweep (module docstring).
        signed_dphi = obs[:, 1, 2] - obs[:, 0, 2]
        dphi = np.abs(signed_dphi)
        arc, dpsi_i, accel, signed_dpsi = per_interval.T
        relative_turn = np.abs(signed_dpsi - signed_dphi)
        travel = np.hypot(obs[:, 1, 0] - obs[:, 0, 0], obs[:, 1, 1] - obs[:, 0, 1])
        w1 = arc + self.half_diagonal * dpsi_i + travel
        norm = np.sqrt(q[..., 0] ** 2 + q[..., 1] ** 2)  # (n, 8)
        radius = (norm[:, :4] + norm[:, 4:]).max(axis=1)
        w0 = 0.5 * radius + 0.5 * w1
        margin = (accel + 2.0 * dphi * w1 + dphi**2 * w0) / 8.0 + kink[:, 0] + kink[:, 1] * w0
        return q, margin, relative_turn

    def _prefilter_gap(self, q: np.ndarray, p: np.ndarray, want_certain: bool = False):
        """Separation [m] of the relative sweep and its part along the part's two pre-filter axes: a lower
        bound of the SAT gap (and so of the distance).  With ``want_certain`` also a (n,) bool that is True
        where an overlap is certain without the SAT: a corner of the sweep inside a rectangle part, or a
        sweep that straddles a road segment's line with its whole extent along the segment within it."""
        if len(p) == 0:
            return (np.zeros(0), np.zeros(0, dtype=bool)) if want_certain else np.zeros(0)
        world = self.world
        axes, extent = world.prefilter_axes[p], world.prefilter_extent[p]  # (n, 2, 2) each
        qx = np.ascontiguousarray(q[..., 0].T)  # (8, n): point-major and C-contiguous, so that min/max
        qy = np.ascontiguousarray(q[..., 1].T)  # reduce over the first axis (30 times faster than otherwise)
        result = np.full(len(p), -np.inf)
        inside = np.ones(qx.shape, dtype=bool)  # (8, n): corner within the extents along both axes
        straddle = np.ones(len(p), dtype=bool)
        for a in range(2):
            proj = qx * axes[:, a, 0] + qy * axes[:, a, 1]  # (8, n)
            high, low = proj.max(axis=0), proj.min(axis=0)
            np.maximum(result, extent[:, a, 0] - high, out=result)
            np.maximum(result, low - extent[:, a, 1], out=result)
            if want_certain:
                inside &= (proj >= extent[:, a, 0]) & (proj <= extent[:, a, 1])
                straddle &= (high >= extent[:, a, 0]) & (low <= extent[:, a, 1]) if a == 0 else (
                    (low >= extent[:, a, 0]) & (high <= extent[:, a, 1]))
        if not want_certain:
            return result
        kind = world.prefilter_kind[p]
        certain = ((kind == 1) & inside.any(axis=0)) | ((kind == 2) & straddle)
        return result, certain

    def _road_prefilter(self, rows: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_prefilter_gap` (with the certain-overlap flags) for road segments p (n,) and the intervals
        starting at the flat sample indices ``rows`` (k * T + i), in closed form: the footprint's projection on
        a unit axis a is centre . a +- (length |a . u| + width |a . v|) / 2 (u, v its axes), and the sweep's
        is the union over the two samples; no corner gathers."""
        world = self.world
        axes = np.take(world.prefilter_axes.reshape(-1, 4), p, axis=0)  # (n, 4): a0x, a0y, a1x, a1y
        extent = np.take(world.prefilter_extent.reshape(-1, 4), p, axis=0)  # (n, 4): lo0, hi0, lo1, hi1
        half_l, half_w = 0.5 * self.length, 0.5 * self.width
        lows, highs = [], []
        for a in range(2):
            ax, ay = axes[:, 2 * a], axes[:, 2 * a + 1]
            low, high = np.inf, -np.inf
            for r in (rows, rows + 1):
                x, y = np.take(self._x, r), np.take(self._y, r)
                c, s = np.take(self._cos, r), np.take(self._sin, r)
                centre = x * ax + y * ay
                radius = half_l * np.abs(c * ax + s * ay) + half_w * np.abs(c * ay - s * ax)
                low, high = np.minimum(low, centre - radius), np.maximum(high, centre + radius)
            lows.append(low)
            highs.append(high)
        result = np.maximum(np.maximum(extent[:, 0] - highs[0], lows[0] - extent[:, 1]),
                            np.maximum(extent[:, 2] - highs[1], lows[1] - extent[:, 3]))
        # Certain: the sweep straddles the segment's line (axis 0, the normal) and lies within its extent
        # along the segment (axis 1), so the line crosses it within the segment.
        certain = ((highs[0] >= extent[:, 0]) & (lows[0] <= extent[:, 1])
                   & (lows[1] >= extent[:, 2]) & (highs[1] <= extent[:, 3]))
        # Certain as well where a segment end lies inside one of the two footprints.
        ends = np.take(world.segment_ends, p, axis=0)  # (n, 4): ax, ay, bx, by
        for r in (rows, rows + 1):
            x, y, c, s = np.take(self._x, r), np.take(self._y, r), np.take(self._cos, r), np.take(self._sin, r)
            inside_a, inside_b = None, None
            for ux, uy, half in ((c, s, half_l), (-s, c, half_w)):
                a_in = np.abs((ends[:, 0] - x) * ux + (ends[:, 1] - y) * uy) <= half
                b_in = np.abs((ends[:, 2] - x) * ux + (ends[:, 3] - y) * uy) <= half
                inside_a = a_in if inside_a is None else inside_a & a_in
                inside_b = b_in if inside_b is None else inside_b & b_in
            certain |= inside_a | inside_b
        return result, certain

    @staticmethod
    def _ego_axes(q: np.ndarray, all_bridges: bool) -> tuple[np.ndarray, np.ndarray]:
        """Normals (x and y, (n, 12 or 20), not unit) of the ego-side SAT axes of the relative sweeps q (n, 8, 2)."""
        n = len(q)
        q0, q1 = q[:, :4], q[:, 4:]
        # Axes of the ego sweep: the rectangle edge directions at both ends and the corner-to-corner bridges that
        # can be edges of the hull: a bridge q0[a] -> q1[b] is a hull edge only when its outward normal lies in
        # the normal cones of corner a of the start and corner b of the end rectangle, which (the end being the
        # start turned by theta, corners in the same counter-clockwise order) overlap only for
        # b = a - kk (mod 4), kk in {floor(theta / 90 deg), that + 1}: 8 of the 16 bridges.  A bridge whose
        # normal is on the boundary of a cone is parallel to a rectangle edge, which is an axis anyway.
        if all_bridges:  # the other 8 bridges add no hull edge, but often a better bound of the distance
            bridges = (q1[:, None, :, :] - q0[:, :, None, :]).reshape(n, 16, 2)
        else:
            e0, e1 = q0[:, 1] - q0[:, 0], q1[:, 1] - q1[:, 0]
            theta = np.arctan2(e0[:, 0] * e1[:, 1] - e0[:, 1] * e1[:, 0],
                               e0[:, 0] * e1[:, 0] + e0[:, 1] * e1[:, 1])
            k_low = np.floor(theta / (0.5 * np.pi)).astype(np.int64)
            corner = np.arange(4)
            rows = np.arange(n)[:, None]
            bridges = np.concatenate([q1[rows, (corner - k_low[:, None]) % 4] - q0,
                                      q1[rows, (corner - k_low[:, None] - 1) % 4] - q0], axis=1)
        ego_axes = np.concatenate([q0[:, 1:3] - q0[:, 0:2], q1[:, 1:3] - q1[:, 0:2], bridges], axis=1)
        ego_x, ego_y = -ego_axes[..., 1], ego_axes[..., 0]  # (n, 12 or 20)
        return ego_x, ego_y

    def _sat_decide(self, q: np.ndarray, p: np.ndarray, lower: np.ndarray, all_bridges: bool = False
                    ) -> np.ndarray:
        """:meth:`_sat` given the pre-filter separation ``lower`` of each pair: for rectangle parts and road
        segments the part's own SAT axes are among the pre-filter's, so the gap is max(lower, separation along
        the ego axes), with the part projected in closed form (centre +- half extent); other parts take
        :meth:`_sat`.  (For road segments the pre-filter's direction axis may raise the gap; it stays a lower
        bound of the distance, <= 0 exactly on contact.)"""
        world = self.world
        gap = np.empty(len(p))
        if len(p) == 0:
            return gap
        kind = world.prefilter_kind[p]
        rest = np.flatnonzero(kind == 0)
        if rest.size:
            gap[rest] = self._sat(q[rest], p[rest], all_bridges=all_bridges)
        fast = np.flatnonzero(kind > 0) if rest.size else slice(None)
        qf, pf = q[fast], p[fast]
        if len(pf) == 0:
            return gap
        ax, ay = _unit_axes(*self._ego_axes(qf, all_bridges))  # (m, 12 or 20)
        qx = np.ascontiguousarray(qf[..., 0].T)[:, :, None]  # (8, m, 1)
        qy = np.ascontiguousarray(qf[..., 1].T)[:, :, None]
        proj = qx * ax + qy * ay  # (8, m, 12 or 20)
        centre, half = world.part_centre[pf], world.part_half[pf]  # (m, 2) each
        mid = centre[:, 0, None] * ax + centre[:, 1, None] * ay
        box = (world.prefilter_kind[pf] == 1)[:, None]
        radius = np.where(box, half[:, 0, None] * np.abs(ax) + half[:, 1, None] * np.abs(ay),
                          np.abs(half[:, 0, None] * ax + half[:, 1, None] * ay))
        separation = np.maximum(mid - radius - proj.max(axis=0), proj.min(axis=0) - mid - radius)
        gap[fast] = np.maximum(separation.max(axis=1), lower[fast])
        return gap

    def _sat(self, q: np.ndarray, p: np.ndarray, all_bridges: bool = True) -> np.ndarray:
        """SAT gap [m] of each relative sweep conv(Q) (n, 8, 2) and its part p (n,): the largest separation
        along the edge normals of both, the bridge directions of the hull and, for discs, the centre-to-corner
        directions (a lower bound of the distance; <= 0 exactly when they intersect or touch)."""
        world = self.world
        n = len(p)
        gap = np.empty(n)
        if n == 0:
            return gap
        ego_x, ego_y = self._ego_axes(q, all_bridges)
        qx = np.ascontiguousarray(q[..., 0].T)  # (8, n): point-major and C-contiguous, so that min/max
        qy = np.ascontiguousarray(q[..., 1].T)  # reduce over the first axis (30 times faster than otherwise)
        counts = world.part_count[p]
        groups = np.unique(counts)
        for count in groups:
            sel = np.flatnonzero(counts == count) if len(groups) > 1 else slice(None)
            ps = p[sel]
            vertices = world._vertices_by_count[int(count)][ps]  # (m, count, 2)
            if count >= 2:
                kept = int(world.part_axes[ps].max())  # rows with fewer repeat their first normal
                extra_x, extra_y = world._normals_by_count[int(count)][:, ps, :kept]  # (2, m, kept) unit normals
            else:  # discs: the centre-to-corner directions make the gap the exact distance
                extra_x, extra_y = (qx[:, sel] - vertices[:, 0, 0]).T, (qy[:, sel] - vertices[:, 0, 1]).T
            ax, ay = _unit_axes(np.concatenate([ego_x[sel], extra_x], axis=1),  # (m, A)
                                np.concatenate([ego_y[sel], extra_y], axis=1))
            proj_q = qx[:, sel, None] * ax + qy[:, sel, None] * ay  # (8, m, A)
            vx, vy = vertices[..., 0].T, vertices[..., 1].T  # (count, m)
            proj_b = vx[:, :, None] * ax + vy[:, :, None] * ay  # (count, m, A)
            radius = world.part_radius[ps][:, None]
            separation = np.maximum(proj_b.min(axis=0) - radius - proj_q.max(axis=0),
                                    proj_q.min(axis=0) - proj_b.max(axis=0) - radius)
            gap[sel] = separation.max(axis=1)
        return gap

    @staticmethod
    def _to_local(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """World points (n, m, 2) into the frames of poses (n, 3)."""
        c, s = np.cos(pose[:, 2])[:, None], np.sin(pose[:, 2])[:, None]
        dx = points[..., 0] - pose[:, None, 0]
        dy = points[..., 1] - pose[:, None, 1]
        return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)

    def _confirm_collisions(self, near: np.ndarray, cand_k: np.ndarray, cand_i: np.ndarray, cand_p: np.ndarray,
                            gap: np.ndarray, margin: np.ndarray, q: np.ndarray, corners: np.ndarray,
                            first_hit: np.ndarray, owner: np.ndarray) -> None:
        """FCL on the near pairs (0 < SAT gap <= threshold) before each trajectory's first SAT-decided
        collision, in (trajectory, time, gap) order; stop at each trajectory's first hit."""
        near = near[cand_i[near] < first_hit[cand_k[near]]]
        if near.size == 0:
            return
        near = near[np.lexsort((gap[near], cand_i[near], cand_k[near]))]
        world, grid = self.world, self.grid
        tested_static: set[tuple[int, int]] = set()
        request = fcl.DistanceRequest()
        for c in near:
            k, i = int(cand_k[c]), int(cand_i[c])
            if i >= first_hit[k]:
                continue
            j = int(world.part_obstacle[cand_p[c]])
            threshold = margin[c] + CONTACT_TOLERANCE
            if world.is_static[j]:
                if (k, i) in tested_static:
                    continue
                tested_static.add((k, i))
                hit_obstacle = self._static_query(np.concatenate([corners[k, i], corners[k, i + 1]]), threshold)
            else:
                # Per-time-step placement: the obstacle at its pose at t_i; the ego sweep is the relative sweep
                # (corners in the obstacle frame at t_i and t_i+1) mapped back to the world with the t_i pose.
                pose0 = grid.poses[j, i]
                c0, s0 = math.cos(pose0[2]), math.sin(pose0[2])
                ego = _ego_sweep_object(q[c] @ np.array([[c0, s0], [-s0, c0]]) + pose0[:2])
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

    def _confirm_off_road(self, near: np.ndarray, cand_k: np.ndarray, cand_i: np.ndarray, gap: np.ndarray,
                          margin: np.ndarray, corners: np.ndarray, first_off: np.ndarray) -> None:
        """FCL distance of the near sweeps to the road's wall mesh, in time order per trajectory, before each
        trajectory's first off-road interval found so far."""
        near = near[cand_i[near] < first_off[cand_k[near]]]
        if near.size == 0:
            return
        near = near[np.lexsort((gap[near], cand_i[near], cand_k[near]))]
        walls = self.world._road_walls
        request = fcl.DistanceRequest()
        tested: set[tuple[int, int]] = set()
        for c in near:
            k, i = int(cand_k[c]), int(cand_i[c])
            if (k, i) in tested or i >= first_off[k]:
                continue
            tested.add((k, i))
            ego = _ego_sweep_object(np.concatenate([corners[k, i], corners[k, i + 1]]))
            if fcl.distance(ego, walls, request, fcl.DistanceResult()) <= margin[c] + CONTACT_TOLERANCE:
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
