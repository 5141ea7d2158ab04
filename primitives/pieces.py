"""Piece tables: a batch of primitives as rows of closed-form pieces, evaluated without Python loops.

A primitive is a chain of pieces of three kinds (T: linear yaw rate, F: friction spiral, R: circle), each
continuing the pose and speed where the previous one ended.  A batch of N primitives shares one column layout
of P piece slots; unused slots have zero duration.  Everything here is vectorized over rows and columns.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .closed_forms import (
    friction_displacement,
    friction_heading,
    friction_log_speed,
    linear_yaw_displacement,
    linear_yaw_heading,
    radius_displacement,
    radius_heading,
)

KIND_NONE, KIND_T, KIND_F, KIND_R = 0, 1, 2, 3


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

    def take(self, rows: np.ndarray) -> RowParams:
        """The rows ``rows`` of every field."""
        return RowParams(**{name: getattr(self, name)[rows] for name in self.__dataclass_fields__})


@dataclass(frozen=True, eq=False)
class PieceTable:
    """N primitives x P piece slots.

    kind : (N, P) int8, KIND_*;  start, duration : (N, P) [s];
    yaw_start, yaw_slope : (N, P) [rad/s], [rad/s^2], s-frame yaw rate of T pieces (unused elsewhere).
    """

    rows: RowParams
    kind: np.ndarray
    start: np.ndarray
    duration: np.ndarray
    yaw_start: np.ndarray
    yaw_slope: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return self.kind.shape

    @cached_property
    def _start_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Heading ``(N, P+1)`` [rad] and complex position ``(N, P+1)`` [m] at every piece start, and the end."""
        n, p = self.shape
        params = _row_columns(self.rows, (n, p))
        v_start = params["v0"] + params["a"] * self.start
        dpsi = _piece_heading(self.kind, v_start, params, self.yaw_start, self.yaw_slope, self.duration)
        local = _piece_displacement(self.kind, v_start, params, self.yaw_start, self.yaw_slope, self.duration)
        heading = np.empty((n, p + 1))
        heading[:, 0] = self.rows.psi0
        np.cumsum(params["s"] * dpsi, axis=1, out=heading[:, 1:])
        heading[:, 1:] += self.rows.psi0[:, None]
        world = np.exp(1j * heading[:, :-1]) * _to_world_side(local, params["s"])
        position = np.empty((n, p + 1), dtype=complex)
        position[:, 0] = self.rows.x0 + 1j * self.rows.y0
        np.cumsum(world, axis=1, out=position[:, 1:])
        position[:, 1:] += position[:, :1]
        return heading, position

    def stop_states(self) -> np.ndarray:
        """``(N, 5)`` states x, y, psi, v, yaw_rate at the stop (v = 0, yaw_rate = 0)."""
        heading, position = self._start_poses
        out = np.zeros((self.shape[0], 5))
        out[:, 0] = position[:, -1].real
        out[:, 1] = position[:, -1].imag
        out[:, 2] = heading[:, -1]
        return out

    def states(self, t: np.ndarray) -> np.ndarray:
        """States at times ``t`` [s], ``(M,)`` or ``(N, M)`` (clipped to [0, t_stop] per row) -> ``(N, M, 5)``.

        Positions are chained from sample to sample inside each piece: every closed form is then evaluated
        over a short step, where it is cheapest and most accurate, and summed from the piece's start pose.
        """
        n, p = self.shape
        t_stop = self.rows.t_stop
        t = np.asarray(t, dtype=float)
        t = np.clip(np.broadcast_to(t, (n, t.shape[-1])), 0.0, t_stop[:, None])
        m = t.shape[1]
        is_sorted = bool(np.all(t[:, 1:] >= t[:, :-1]))
        if not is_sorted:
            order = np.argsort(t, axis=1, kind="stable")
            t = np.take_along_axis(t, order, axis=1)
        # Row-wise searchsorted in one call: normalise each row's times to [0, 1] and offset row i by i.
        offsets = np.arange(n, dtype=float)[:, None]
        keys = (self.start / t_stop[:, None] + offsets).ravel()
        flat = np.searchsorted(keys, (t / t_stop[:, None] + offsets).ravel(), side="right") - 1
        col = np.clip(flat.reshape(n, m) - np.arange(n)[:, None] * p, 0, p - 1)
        row = np.broadcast_to(np.arange(n)[:, None], (n, m))

        params = _row_columns(self.rows, (n, m))
        kind = self.kind[row, col]
        yaw_start, yaw_slope = self.yaw_start[row, col], self.yaw_slope[row, col]
        piece_start = self.start[row, col]
        v_start = params["v0"] + params["a"] * piece_start
        tau = np.maximum(t - piece_start, 0.0)
        same_piece = np.zeros((n, m), dtype=bool)
        same_piece[:, 1:] = col[:, 1:] == col[:, :-1]
        anchor = np.zeros((n, m))  # time since the piece start of the previous sample in the same piece
        anchor[:, 1:] = np.where(same_piece[:, 1:], tau[:, :-1], 0.0)

        a = params["a"]
        heading, position = self._start_poses
        psi_start = heading[row, col]
        psi_anchor = psi_start + params["s"] * _piece_heading(kind, v_start, params, yaw_start, yaw_slope, anchor)
        step = _piece_displacement(kind, v_start + a * anchor, params, yaw_start + yaw_slope * anchor, yaw_slope,
                                   tau - anchor)
        world = np.exp(1j * psi_anchor) * _to_world_side(step, params["s"])
        chained = np.cumsum(world, axis=1)
        run_first = np.maximum.accumulate(np.where(same_piece, 0, np.arange(m)[None, :]), axis=1)
        before_run = np.take_along_axis(chained, run_first, axis=1) - np.take_along_axis(world, run_first, axis=1)
        xy = position[row, col] + (chained - before_run)

        out = np.empty((n, m, 5))
        out[..., 0] = xy.real
        out[..., 1] = xy.imag
        out[..., 2] = psi_start + params["s"] * _piece_heading(kind, v_start, params, yaw_start, yaw_slope, tau)
        at_rest = t >= t_stop[:, None]  # exactly at rest from t_stop on, not a rounding residue away
        v = np.where(at_rest, 0.0, np.maximum(v_start + a * tau, 0.0))
        out[..., 3] = v
        out[..., 4] = np.where(at_rest, 0.0,
                               params["s"] * _piece_yaw_rate(kind, v, params, yaw_start, yaw_slope, tau))
        if is_sorted:
            return out
        unsorted = np.empty_like(out)
        np.put_along_axis(unsorted, order[..., None], out, axis=1)
        return unsorted


def _row_columns(rows: RowParams, shape: tuple[int, int]) -> dict[str, np.ndarray]:
    """Per-row constants as read-only ``shape`` views (no copies)."""
    return {name: np.broadcast_to(value[:, None], shape) for name, value in vars(rows).items()}


def _to_world_side(local: np.ndarray, s: np.ndarray) -> np.ndarray:
    """s-frame displacement -> displacement for steering direction s (a right turn mirrors a left turn)."""
    return np.where(s > 0, local, np.conj(local))


def _piece_heading(kind, v_start, params, yaw_start, yaw_slope, tau) -> np.ndarray:
    """Heading change [rad] of each piece after ``tau`` [s] (s-frame)."""
    dpsi = np.zeros(kind.shape)
    for code in (KIND_T, KIND_F, KIND_R):
        sel = (kind == code) & (tau > 0.0)  # zero-length steps turn nothing
        if not sel.any():
            continue
        tau1 = tau[sel]
        if code == KIND_T:
            dpsi[sel] = linear_yaw_heading(yaw_start[sel], yaw_slope[sel], tau1)
        elif code == KIND_F:
            dpsi[sel] = friction_heading(params["z"][sel], friction_log_speed(v_start[sel], params["a"][sel], tau1))
        else:
            dpsi[sel] = radius_heading(v_start[sel], params["a"][sel], params["r_turn"][sel], tau1)
    return dpsi


def _piece_displacement(kind, v_start, params, yaw_start, yaw_slope, tau) -> np.ndarray:
    """Local complex displacement [m] of each piece after ``tau`` [s] (s-frame, start heading 0)."""
    local = np.zeros(kind.shape, dtype=complex)
    for code in (KIND_T, KIND_F, KIND_R):
        sel = (kind == code) & (tau > 0.0)  # zero-length steps move nothing
        if not sel.any():
            continue
        v1, a1, tau1 = v_start[sel], params["a"][sel], tau[sel]
        if code == KIND_T:
            local[sel] = linear_yaw_displacement(v1, a1, yaw_start[sel], yaw_slope[sel], tau1)
        elif code == KIND_F:
            local[sel] = friction_displacement(v1, a1, params["z"][sel], friction_log_speed(v1, a1, tau1))
        else:
            r_turn = params["r_turn"][sel]
            local[sel] = radius_displacement(r_turn, radius_heading(v1, a1, r_turn, tau1))
    return local


def _piece_yaw_rate(kind, v, params, yaw_start, yaw_slope, tau):
    """s-frame yaw rate [rad/s] at speed ``v`` (already clipped at 0) inside each piece."""
    with np.errstate(divide="ignore", invalid="ignore"):
        friction = np.where(v > 0.0, params["friction"] / v, 0.0)
    yaw = np.where(kind == KIND_T, yaw_start + yaw_slope * tau, 0.0)
    yaw = np.where(kind == KIND_F, friction, yaw)
    return np.where(kind == KIND_R, v / params["r_turn"], yaw)
