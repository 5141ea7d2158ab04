"""Braking area (paper Section III-C): where a hard-braking vehicle can come to a stop under uncertainty.

For one parameter set the Basic Model's stop positions over b in [-1, b_max] and both steering directions trace
a closed curve (straight braking at its tip); the region it encloses is that set's braking area.  Uncertain
parameters and start states are given as intervals, each sampled at ``samples`` evenly spaced values; the area
is estimated non-formally, as the paper does, by the union of the shapes of all combinations (and, coarser but
convex, by the hull of all stop positions).  This is a sampled estimate, not a formal reachable set.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import shapely

from .basic import basic_table
from .errors import InvalidParameterError, require_finite
from .params import VehicleParams
from .state import State


@dataclass(frozen=True)
class BrakingArea:
    """Result of :func:`braking_area`.

    Attributes
    ----------
    union : shapely Polygon or MultiPolygon
        Union of the per-combination braking areas, [m].
    hull : shapely Polygon
        Convex hull of all sampled stop positions, [m].
    points : (M, 2) ndarray
        All sampled stop positions, [m].
    combinations : int
        Number of sampled parameter/start combinations.
    """

    union: shapely.Geometry
    hull: shapely.Geometry
    points: np.ndarray
    combinations: int


def _interval(name: str, value, default: float, positive: bool = False) -> tuple[float, float]:
    if value is None:
        return default, default
    if np.ndim(value) == 0:
        lo = hi = require_finite(name, value)
    else:
        if len(value) != 2:
            raise InvalidParameterError(
                f"{name} must be a number or an interval (lo, hi), got {value!r}", field=name, value=value
            )
        lo, hi = (require_finite(f"{name}[{i}]", x) for i, x in enumerate(value))
    if lo > hi:
        raise InvalidParameterError(
            f"{name} interval must have lo <= hi, got ({lo!r}, {hi!r})", field=name, limit="lo <= hi", value=[lo, hi]
        )
    if positive and lo <= 0.0:
        raise InvalidParameterError(f"{name} must be > 0, got lower bound {lo!r}", field=name, limit="> 0", value=lo)
    return lo, hi


def braking_area(
    params: VehicleParams,
    state: State,
    *,
    a_max=None,
    r_turn=None,
    v0=None,
    psi0=None,
    x0=None,
    y0=None,
    samples: int = 3,
    b_max: float = -0.1,
    n_b: int = 60,
) -> BrakingArea:
    """Sample the braking area of the Basic Model under interval uncertainty.

    Parameters
    ----------
    params : VehicleParams
        Nominal parameters (a_max, r_turn are used where no interval is given).
    state : State
        Nominal start (x, y, psi, v; its yaw rate is ignored, as in the Basic Model).
    a_max, r_turn, v0, psi0, x0, y0 : float or (lo, hi), optional
        Intervals [m/s^2], [m], [m/s], [rad], [m], [m]; a number fixes the value; None takes the nominal one.
    samples : int
        Values sampled per interval (the paper uses 3).  The number of combinations is samples**(#intervals).
    b_max : float
        Weakest braking considered, in (-1, -0.05]: b runs over [-1, b_max] (b -> 0 never stops).
    n_b : int
        Number of b values per direction.
    """
    if not isinstance(params, VehicleParams):
        raise InvalidParameterError(f"params must be a VehicleParams, got {type(params).__name__}", field="params")
    if not isinstance(samples, (int, np.integer)) or samples < 1 or samples > 50:
        raise InvalidParameterError(
            f"samples must be an integer in [1, 50], got {samples!r}", field="samples", limit="[1, 50]", value=samples
        )
    if not isinstance(n_b, (int, np.integer)) or n_b < 2:
        raise InvalidParameterError(f"n_b must be an integer >= 2, got {n_b!r}", field="n_b", limit=">= 2", value=n_b)
    b_max = require_finite("b_max", b_max)
    if not -1.0 < b_max <= -0.05:  # weaker braking spirals for very long: its outline is no useful area
        raise InvalidParameterError(
            f"b_max must be in (-1, -0.05], got {b_max!r}", field="b_max", limit="(-1, -0.05]", value=b_max
        )
    intervals = {
        "a_max": _interval("a_max", a_max, params.a_max, positive=True),
        "r_turn": _interval("r_turn", r_turn, params.r_turn, positive=True),
        "v0": _interval("v0", v0, state.v, positive=True),
        "psi0": _interval("psi0", psi0, state.psi),
        "x0": _interval("x0", x0, state.x),
        "y0": _interval("y0", y0, state.y),
    }
    grids = [np.unique(np.linspace(lo, hi, samples)) for lo, hi in intervals.values()]
    combos = np.array(list(itertools.product(*grids)))  # (C, 6): a_max, r_turn, v0, psi0, x0, y0
    n_combos = combos.shape[0]

    # Outline per combination: s = -1 from b_max to -1, then s = +1 from -1 back to b_max.
    b_line = np.linspace(b_max, -1.0, n_b)
    b_outline = np.concatenate([b_line, b_line[::-1][1:]])
    s_outline = np.concatenate([-np.ones(n_b), np.ones(n_b - 1)])
    k = b_outline.size
    rows = np.repeat(combos, k, axis=0)
    starts = np.column_stack([rows[:, 4], rows[:, 5], rows[:, 3], rows[:, 2], np.zeros(rows.shape[0])])
    table, _ = basic_table(starts, rows[:, 0], rows[:, 1], np.tile(b_outline, n_combos), np.tile(s_outline, n_combos))
    points = table.stop_states()[:, :2]
    outlines = points.reshape(n_combos, k, 2)
    shapes = shapely.make_valid(shapely.polygons(outlines))
    union = shapely.union_all(shapes)
    hull = shapely.convex_hull(shapely.multipoints(points))
    return BrakingArea(union=union, hull=hull, points=points, combinations=n_combos)
