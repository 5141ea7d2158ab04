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
        params = _broadcast_rows(self.rows, p)
        v_start = params["v0"] + params["a"] * self.start
        dpsi, local = _piece_motion(self.kind, v_start, params, self.yaw_start, self.yaw_slope, self.duration)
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
        """States at times ``t`` [s], ``(N, M)`` (clipped to [0, t_stop] per row) -> ``(N, M, 5)``."""
        n, p = self.shape
        t_stop = self.rows.t_stop
        t = np.clip(np.broadcast_to(np.asarray(t, dtype=float), (n, np.shape(t)[-1])), 0.0, t_stop[:, None])
        m = t.shape[1]
        # Row-wise searchsorted in one call: normalise each row's times to [0, 1] and offset row i by i.
        offsets = np.arange(n, dtype=float)[:, None]
        keys = (self.start / t_stop[:, None] + offsets).ravel()
        queries = (t / t_stop[:, None] + offsets).ravel()
        flat = np.searchsorted(keys, queries, side="right") - 1
        col = np.clip(flat - np.repeat(np.arange(n) * p, m), 0, p - 1).reshape(n, m)
        row = np.broadcast_to(np.arange(n)[:, None], (n, m))
        tau = np.maximum(t - self.start[row, col], 0.0)
        params = {name: value[row] for name, value in vars(self.rows).items()}
        v_start = params["v0"] + params["a"] * self.start[row, col]
        kind = self.kind[row, col]
        dpsi, local = _piece_motion(kind, v_start, params, self.yaw_start[row, col], self.yaw_slope[row, col], tau)
        heading, position = self._start_poses
        psi_start = heading[row, col]
        out = np.empty((n, m, 5))
        xy = position[row, col] + np.exp(1j * psi_start) * _to_world_side(local, params["s"])
        out[..., 0] = xy.real
        out[..., 1] = xy.imag
        out[..., 2] = psi_start + params["s"] * dpsi
        v = np.maximum(v_start + params["a"] * tau, 0.0)
        out[..., 3] = v
        out[..., 4] = params["s"] * _piece_yaw_rate(kind, v, params, self.yaw_start[row, col],
                                                    self.yaw_slope[row, col], tau)
        return out


def _broadcast_rows(rows: RowParams, columns: int) -> dict[str, np.ndarray]:
    return {name: np.repeat(value[:, None], columns, axis=1) for name, value in vars(rows).items()}


def _to_world_side(local: np.ndarray, s: np.ndarray) -> np.ndarray:
    """s-frame displacement -> displacement for steering direction s (a right turn mirrors a left turn)."""
    return np.where(s > 0, local, np.conj(local))


def _piece_motion(kind, v_start, params, yaw_start, yaw_slope, tau):
    """Heading change [rad] and local complex displacement [m] of each piece after ``tau`` [s] (s-frame)."""
    dpsi = np.zeros(kind.shape)
    local = np.zeros(kind.shape, dtype=complex)
    a = params["a"]
    for code in (KIND_T, KIND_F, KIND_R):
        sel = (kind == code) & (tau > 0.0)  # zero-length slots move nothing
        if not sel.any():
            continue
        v1, a1, tau1 = v_start[sel], a[sel], tau[sel]
        if code == KIND_T:
            w1, m1 = yaw_start[sel], yaw_slope[sel]
            dpsi[sel] = linear_yaw_heading(w1, m1, tau1)
            local[sel] = linear_yaw_displacement(v1, a1, w1, m1, tau1)
        elif code == KIND_F:
            z1 = params["z"][sel]
            log_speed = friction_log_speed(v1, a1, tau1)
            dpsi[sel] = friction_heading(z1, log_speed)
            local[sel] = friction_displacement(v1, a1, z1, log_speed)
        else:
            phi = radius_heading(v1, a1, params["r_turn"][sel], tau1)
            dpsi[sel] = phi
            local[sel] = radius_displacement(params["r_turn"][sel], phi)
    return dpsi, local


def _piece_yaw_rate(kind, v, params, yaw_start, yaw_slope, tau):
    """s-frame yaw rate [rad/s] at speed ``v`` (already clipped at 0) inside each piece."""
    with np.errstate(divide="ignore", invalid="ignore"):
        friction = np.where(v > 0.0, params["friction"] / v, 0.0)
    yaw = np.where(kind == KIND_T, yaw_start + yaw_slope * tau, 0.0)
    yaw = np.where(kind == KIND_F, friction, yaw)
    return np.where(kind == KIND_R, v / params["r_turn"], yaw)
