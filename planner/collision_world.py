"""The world of a collision check: a scenario's obstacles and road as convex parts, built once per scenario.

Each obstacle is held as convex parts (vertices in the obstacle's local frame, radius > 0 for discs; a polygon
as convex pieces), the road boundary as two-vertex parts of the pseudo obstacle ``ROAD``, and all parts packed
into the arrays the compiled kernels read (layout: ``planner._collision_kernels``).  The FCL objects of the same
shapes (``planner.collision_fcl``) and the obstacles' motion on time grids (``planner.collision_grids``) hang off
the world.  Units: m, s, rad.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import shapely

from . import _collision_kernels as kernels
from .collision_fcl import FclScene
from .collision_geometry import ROAD, obstacle_parts, road_segments
from .collision_grids import TimeGrid, TimeGrids

ACTIVE_MASK_CACHE_SIZE = 16  # sets of excluded obstacles whose masks are kept


class CollisionWorld:
    """The obstacle side of the check, built once per scenario.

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
        self.id_or_none: tuple[str | None, ...] = (*self.ids, None)  # index -1: None
        self.is_static = np.array([o.is_static for o in self.obstacles], dtype=bool)
        parts = [obstacle_parts(obstacle) for obstacle in self.obstacles]
        part_vertices: list[np.ndarray] = []
        part_radius: list[float] = []
        part_obstacle: list[int] = []
        for index, pieces in enumerate(parts):
            for vertices, radius in pieces:
                part_vertices.append(vertices)
                part_radius.append(radius)
                part_obstacle.append(index)
        # Road boundary: segments as two-vertex parts of the pseudo obstacle ROAD (and an FCL wall mesh).
        self.road_geometry = road_geometry
        segments = None
        if road_geometry is not None:
            segments = road_segments(road_geometry)
            for a, b in segments:
                part_vertices.append(np.array([a, b]))
                part_radius.append(0.0)
                part_obstacle.append(ROAD)
            shapely.prepare(road_geometry)
        self.fcl = FclScene(self.obstacles, self.is_static, parts, segments)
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
            if part_obstacle[p] == ROAD:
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
            if part_obstacle[p] == ROAD:
                self.part_centre[p], self.part_half[p] = 0.5 * (v[0] + v[1]), 0.5 * (v[1] - v[0])
            else:
                lo, hi = v.min(axis=0), v.max(axis=0)
                self.part_centre[p], self.part_half[p] = 0.5 * (lo + hi), 0.5 * (hi - lo)
        # Road segments' end points (P, 4): ax, ay, bx, by (zeros for other parts).
        self.segment_ends = np.zeros((len(part_vertices), 4))
        for p, v in enumerate(part_vertices):
            if part_obstacle[p] == ROAD:
                self.segment_ends[p] = v.ravel()
        # Parts for the certain-overlap test of the pre-filter: 1 = the part is the box of its pre-filter
        # extents (rectangles), 2 = a road segment (zero extent along its normal), 0 = neither.
        self.prefilter_kind = np.zeros(len(part_vertices), dtype=np.int64)
        for p, (v, r) in enumerate(zip(part_vertices, part_radius, strict=True)):
            if part_obstacle[p] == ROAD:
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
        self.grids = TimeGrids(self)
        self._active_masks: dict[frozenset[str], np.ndarray] = {}
        # the owner of each part and -1 last, so that the kernel's "no part" (-1) maps to "no obstacle" (-1)
        self.part_owner = np.append(self.part_obstacle, -1)

    @classmethod
    def from_scenario(cls, scenario: Any, *, exclude_ids: Iterable[str] = frozenset()) -> CollisionWorld:
        """World of ``scenario``'s obstacles (minus ``exclude_ids``) and its road."""
        excluded = frozenset(exclude_ids)
        obstacles = [o for o in scenario.obstacles if o.id not in excluded]
        road = None if scenario.road is None else scenario.road.geometry
        return cls(obstacles, road, vehicle_size=(scenario.vehicle.length, scenario.vehicle.width))

    def active_mask(self, excluded: frozenset[str]) -> np.ndarray:
        """(N,) bool: the obstacles not in ``excluded`` (cached per set)."""
        mask = self._active_masks.get(excluded)
        if mask is None:
            mask = np.array([i not in excluded for i in self.ids], dtype=bool)
            if len(self._active_masks) < ACTIVE_MASK_CACHE_SIZE:
                self._active_masks[excluded] = mask
        return mask

    def prepare(self, dt: float, duration: float) -> None:
        """Build the obstacle side of every uniform grid k * dt up to ``duration`` [s] now.

        The base grid that their checks slice (see :meth:`time_grid`), with the kernel's tables and boxes for all
        obstacles active, e.g. before a time budget starts.
        """
        self.grids.prepare(dt, duration)

    def time_grid(self, t: np.ndarray) -> TimeGrid:
        """Obstacle poses, presence, kink deviations and part AABBs on the grid ``t`` (T,) [s] (cached, LRU).

        A uniform grid t = (m0 + k) * step (the planner's: every node at a multiple of its dt) is a slice of one
        base grid per step, computed once for as long as needed, so a new time offset costs a slice, not a
        recomputation (the sliced arrays are the ones the grid itself would give, up to rounding of t).
        """
        return self.grids.get(t)
