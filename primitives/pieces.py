"""Piece tables: a batch of primitives as rows of closed-form pieces, evaluated in compiled kernels.

A primitive is a chain of pieces of four kinds (exact T: steering at the rate limit, curvature linear in time,
so a quadratic yaw rate; T: a chord of the paper's linearization, a linear yaw rate; F: friction spiral; R:
circle), each continuing the pose and speed where the previous one ended.  A batch of N primitives shares one
column layout of P piece slots; unused slots have zero duration.  The kernels (numba) loop over rows, pieces and
samples: a batch of a few dozen short trajectories would otherwise cost hundreds of small numpy calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .closed_forms import (
    exact_t_displacement,
    exact_t_heading,
    friction_displacement,
    friction_heading,
    friction_log_speed,
    linear_yaw_displacement,
    linear_yaw_heading,
    radius_displacement,
    radius_heading,
)
from .compiled import njit

KIND_NONE, KIND_T, KIND_F, KIND_R, KIND_T_EXACT = 0, 1, 2, 3, 4  # KIND_T: a chord (linear yaw rate)


@dataclass(frozen=True, eq=False)
class RowParams:
    """Per-primitive constants, each ``(N,)``.

    x0, y0 [m], psi0 [rad], v0 [m/s]: start; a [m/s^2] = b * a_max (< 0); friction [m/s^2] = a_max sqrt(1-b^2);
    z [-] = sqrt(1-b^2)/b; r_turn [m]; s [-] = +1 left / -1 right.
    """

    x0: np.ndarray
    y0: np.ndarray
    psi0: np.ndarray
    v0: np.ndarray
    a: np.ndarray
    friction: np.ndarray
    z: np.ndarray
    r_turn: np.ndarray
    s: np.ndarray

    @property
    def t_stop(self) -> np.ndarray:
        """Time to standstill [s], ``(N,)``."""
        return -self.v0 / self.a


@dataclass(frozen=True, eq=False)
class PieceTable:
    """N primitives x P piece slots.

    kind : (N, P) int8, KIND_*;  start, duration : (N, P) [s];
    yaw_start, yaw_slope : (N, P), the s-frame coefficients of T pieces (unused elsewhere): on chords (KIND_T)
        the yaw rate [rad/s] at the piece start and its slope [rad/s^2]; on exact T pieces (KIND_T_EXACT) the
        curvature [1/m] at the piece start and its rate [1/(m s)].  Both are linear in the time in the piece,
        so a sample step shifts them alike.
    """

    rows: RowParams
    kind: np.ndarray
    start: np.ndarray
    duration: np.ndarray
    yaw_start: np.ndarray
    yaw_slope: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        """(primitives, pieces) of the table."""
        return self.kind.shape

    @cached_property
    def _start_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Heading ``(N, P+1)`` [rad] and position ``(N, P+1, 2)`` [m] at every piece start, and the end."""
        return _start_poses_kernel(*self._kernel_args())

    def _kernel_args(self) -> tuple[np.ndarray, ...]:
        rows = self.rows
        columns = (rows.x0, rows.y0, rows.psi0, rows.v0, rows.a, rows.friction, rows.z, rows.r_turn, rows.s)
        table = (self.start, self.duration, self.yaw_start, self.yaw_slope)
        return (
            tuple(np.ascontiguousarray(c, dtype=float) for c in columns),
            np.ascontiguousarray(self.kind),
            tuple(np.ascontiguousarray(c, dtype=float) for c in table),
        )

    def stop_states(self) -> np.ndarray:
        """``(N, 5)`` states x, y, psi, v, yaw_rate at the stop (v = 0, yaw_rate = 0)."""
        heading, position = self._start_poses
        out = np.zeros((self.shape[0], 5))
        out[:, :2] = position[:, -1]
        out[:, 2] = heading[:, -1]
        return out

    def states(self, t: np.ndarray) -> np.ndarray:
        """States at times ``t`` [s], ``(M,)`` or ``(N, M)`` (clipped to [0, t_stop] per row) -> ``(N, M, 5)``.

        Positions are chained from sample to sample inside each piece: every closed form is then evaluated
        over a short step, where it is cheapest and most accurate, and summed from the piece's start pose.
        """
        t = np.asarray(t, dtype=float)
        times = np.ascontiguousarray(t.reshape(-1, t.shape[-1]))
        if times.shape[0] not in (1, self.shape[0]):
            raise ValueError(f"t must be (M,) or (N, M) with N = {self.shape[0]}, got shape {t.shape}")
        heading, position = self._start_poses
        return _states_kernel(*self._kernel_args(), heading, position, times)


def columns_states(
    rows: tuple[np.ndarray, ...], kind: np.ndarray, table: tuple[np.ndarray, ...], times: np.ndarray
) -> np.ndarray:
    """Evaluate :meth:`PieceTable.states` on arrays already in the kernels' layout.

    ``rows`` and ``table`` as below, each C-contiguous float64, ``kind`` C-contiguous int8, ``times``
    C-contiguous (1, M) or (N, M) [s]; no table is built: for callers that made them so (``ExtendedActions``).
    """
    heading, position = _start_poses_kernel(rows, kind, table)
    return _states_kernel(rows, kind, table, heading, position, times)


# --- compiled kernels: one row at a time, one piece or sample at a time ---------------------------------------
# rows = (x0, y0, psi0, v0, a, friction, z, r_turn, s) and table = (start, duration, yaw_start, yaw_slope) as in
# RowParams and PieceTable.


@njit(error_model="numpy")
def _piece_heading(kind, v_start, a, z, r_turn, yaw_start, yaw_slope, tau) -> float:
    """Heading change [rad] of a piece after ``tau`` [s] (s-frame)."""
    if tau <= 0.0:  # zero-length steps turn nothing
        return 0.0
    if kind == KIND_T_EXACT:
        return exact_t_heading(v_start, a, yaw_start, yaw_slope, tau)
    if kind == KIND_T:
        return linear_yaw_heading(yaw_start, yaw_slope, tau)
    if kind == KIND_F:
        return friction_heading(z, friction_log_speed(v_start, a, tau))
    if kind == KIND_R:
        return radius_heading(v_start, a, r_turn, tau)
    return 0.0


@njit(error_model="numpy")
def _piece_displacement(kind, v_start, a, z, r_turn, yaw_start, yaw_slope, tau) -> complex:
    """Local complex displacement [m] of a piece after ``tau`` [s] (s-frame, start heading 0)."""
    if tau <= 0.0:  # zero-length steps move nothing
        return 0j
    if kind == KIND_T_EXACT:
        return exact_t_displacement(v_start, a, yaw_start, yaw_slope, tau)
    if kind == KIND_T:
        return linear_yaw_displacement(v_start, a, yaw_start, yaw_slope, tau)
    if kind == KIND_F:
        return friction_displacement(v_start, a, z, friction_log_speed(v_start, a, tau))
    if kind == KIND_R:
        return radius_displacement(r_turn, radius_heading(v_start, a, r_turn, tau))
    return 0j


@njit(error_model="numpy")
def _piece_yaw_rate(kind, v, friction, r_turn, yaw_start, yaw_slope, tau) -> float:
    """s-frame yaw rate [rad/s] at speed ``v`` [m/s] (already clipped at 0) inside a piece."""
    if kind == KIND_T_EXACT:
        return v * (yaw_start + yaw_slope * tau)
    if kind == KIND_T:
        return yaw_start + yaw_slope * tau
    if kind == KIND_F:
        return friction / v if v > 0.0 else 0.0
    if kind == KIND_R:
        return v / r_turn
    return 0.0


@njit(error_model="numpy")
def _world(local: complex, heading: float, s: float) -> complex:
    """s-frame displacement ``local`` [m] rotated to ``heading`` [rad]; a right turn mirrors a left turn."""
    if s < 0.0:
        local = local.conjugate()
    return complex(math.cos(heading), math.sin(heading)) * local


@njit(error_model="numpy")
def _start_poses_kernel(rows, kind, table):
    x0, y0, psi0, v0, a, friction, z, r_turn, s = rows
    start, duration, yaw_start, yaw_slope = table
    n, p = kind.shape
    heading = np.empty((n, p + 1))
    position = np.empty((n, p + 1, 2))
    for i in range(n):
        heading[i, 0] = psi0[i]
        position[i, 0, 0] = x0[i]
        position[i, 0, 1] = y0[i]
        turned = 0.0  # summed apart from the start pose: psi0 and (x0, y0) may be large
        moved = 0j
        for k in range(p):
            v_start = v0[i] + a[i] * start[i, k]
            args = (kind[i, k], v_start, a[i], z[i], r_turn[i], yaw_start[i, k], yaw_slope[i, k], duration[i, k])
            moved += _world(_piece_displacement(*args), heading[i, k], s[i])
            turned += s[i] * _piece_heading(*args)
            heading[i, k + 1] = psi0[i] + turned
            position[i, k + 1, 0] = x0[i] + moved.real
            position[i, k + 1, 1] = y0[i] + moved.imag
    return heading, position


@njit(error_model="numpy")
def _states_kernel(rows, kind, table, heading, position, times):
    x0, y0, psi0, v0, a, friction, z, r_turn, s = rows
    start, duration, yaw_start, yaw_slope = table
    n, p = kind.shape
    m = times.shape[1]
    out = np.empty((n, m, 5))
    t = np.empty(m)
    for i in range(n):
        t_stop = -v0[i] / a[i]
        row_times = times[i if times.shape[0] > 1 else 0]
        is_sorted = True
        for j in range(m):
            t[j] = min(max(row_times[j], 0.0), t_stop)
            if j > 0 and t[j] < t[j - 1]:
                is_sorted = False
        order = np.arange(m) if is_sorted else np.argsort(t, kind="mergesort")
        col = 0
        previous_col = -1
        previous_tau = previous_psi = 0.0  # time [s] in the piece and heading [rad] of the previous sample
        run = 0j  # displacement since the start of the current piece [m]
        for q in range(m):
            j = order[q]
            while col + 1 < p and start[i, col + 1] <= t[j]:  # the last piece starting at or before t
                col += 1
            piece_start = start[i, col]
            tau = max(t[j] - piece_start, 0.0)
            if col != previous_col:
                previous_tau, previous_psi, run = 0.0, heading[i, col], 0j
            v_start = v0[i] + a[i] * piece_start
            k, w1, slope = kind[i, col], yaw_start[i, col], yaw_slope[i, col]
            if tau > previous_tau:
                step = _piece_displacement(
                    k,
                    v_start + a[i] * previous_tau,
                    a[i],
                    z[i],
                    r_turn[i],
                    w1 + slope * previous_tau,
                    slope,
                    tau - previous_tau,
                )
                run += _world(step, previous_psi, s[i])
            psi = heading[i, col] + s[i] * _piece_heading(k, v_start, a[i], z[i], r_turn[i], w1, slope, tau)
            out[i, j, 0] = position[i, col, 0] + run.real
            out[i, j, 1] = position[i, col, 1] + run.imag
            out[i, j, 2] = psi
            if t[j] >= t_stop:  # exactly at rest from t_stop on, not a rounding residue away
                out[i, j, 3] = 0.0
                out[i, j, 4] = 0.0
            else:
                v = max(v_start + a[i] * tau, 0.0)
                out[i, j, 3] = v
                out[i, j, 4] = s[i] * _piece_yaw_rate(k, v, friction[i], r_turn[i], w1, slope, tau)
            previous_col, previous_tau, previous_psi = col, tau, psi
    return out
