"""The collision checker's result, its tolerances and its input checks.

``CollisionReport`` is what :func:`planner.check_trajectories` returns; what its fields guarantee is derived in
docs/collision.md.  The ``checked_*`` functions turn a caller's arguments into what the checker works on, or raise
:class:`CollisionInputError` naming the argument and the value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from primitives import FailsafeError

CONTACT_TOLERANCE = 1e-5
"""Added to every sweep margin, [m]: absorbs FCL's GJK tolerance (about 1e-6 m) and rounding, so that a
grazing contact is reported as a collision rather than missed."""

DEFAULT_CLEARANCE_HORIZON = 2.0
"""Default cap of ``min_clearance``, [m]; obstacle pairs farther apart than this are not measured."""


class CollisionInputError(FailsafeError):
    """Bad input to the collision checker (shapes, NaN, times); the message names the argument and value."""


@dataclass(frozen=True)
class CollisionReport:
    """Outcome of :func:`planner.check_trajectories` for K trajectories.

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
        Signed lower bound of the clearance (docs/collision.md), capped at ``clearance_horizon``.
    off_road : (K,) bool ndarray
    first_off_road_time : (K,) float ndarray, [s]
        nan when the trajectory stays on the road (or the scenario has no road).
    margin : (K,) float ndarray, [m]
        Largest sweep inflation for each trajectory: the ego's own over all intervals and those of the obstacle
        pairs within contact reach examined for the decision (intervals up to the first collision).
    false_alarm_bound : (K,) float ndarray, [m]
        A reported collision means the true footprint came within this distance of the obstacle; over the same
        intervals and pairs as ``margin``.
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


def empty_report(horizon: float) -> CollisionReport:
    """Return the report of zero trajectories."""
    empty = np.zeros(0)
    return CollisionReport(
        np.zeros(0, dtype=bool), empty, [], empty, np.zeros(0, dtype=bool), empty, empty, empty, True, horizon
    )


def checked_times_and_poses(t: Any, poses: Any) -> tuple[np.ndarray, np.ndarray]:
    """``t`` (T,) and ``poses`` (K, T, 3) as float arrays, checked: T >= 1, finite, t[0] = 0, strictly increasing."""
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


def checked_horizon_and_offset(clearance_horizon: float, t_offset: float) -> float:
    """Check ``clearance_horizon`` (finite, >= 0 m) and ``t_offset`` (finite, s); returns t_offset as a float."""
    if not (clearance_horizon >= 0.0 and math.isfinite(clearance_horizon)):
        raise CollisionInputError(f"clearance_horizon must be finite and >= 0 m, got {clearance_horizon!r}")
    if not math.isfinite(t_offset):
        raise CollisionInputError(f"t_offset must be finite, got {t_offset!r}")
    return float(t_offset)


def checked_vehicle_size(vehicle_size: Any) -> tuple[float, float]:
    """(length, width) [m] as floats, checked: both finite and > 0."""
    length, width = (float(v) for v in vehicle_size)
    if not (length > 0.0 and width > 0.0 and math.isfinite(length) and math.isfinite(width)):
        raise CollisionInputError(f"vehicle_size must be two finite sizes > 0 m, got {vehicle_size!r}")
    return length, width
