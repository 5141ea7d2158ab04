"""CTRA baseline (paper Section III-B): constant turn rate and acceleration within each step dt.

The yaw rate of each step is the Basic Model's at the step start, ``s min(a_max sqrt(1-b^2) / v, v / r_turn)``,
held constant over the step; the last step is shortened so that it ends exactly at the stop.  Vectorized over
b (and s); the time stepping itself is the sequential loop the closed form avoids.
"""

from __future__ import annotations

import math

import numpy as np

from .compiled import njit
from .errors import InvalidParameterError, require_finite
from .extended import validate_inputs
from .params import VehicleParams

_SMALL_TURN = 1e-6  # [rad] below |omega dt| the straight-line Taylor form is more accurate than the CTRA formula


def _ctra_step(x, y, psi, v, omega, a, dt):
    """One CTRA step of length ``dt`` [s] (arrays); returns the new x, y, psi, v."""
    turn = omega * dt
    psi_new = psi + turn
    v_new = v + a * dt
    small = np.abs(turn) < _SMALL_TURN
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(small, 1.0, omega)
        dx = (v_new * w * np.sin(psi_new) + a * np.cos(psi_new) - v * w * np.sin(psi) - a * np.cos(psi)) / (w * w)
        dy = (-v_new * w * np.cos(psi_new) + a * np.sin(psi_new) + v * w * np.cos(psi) - a * np.sin(psi)) / (w * w)
    distance = v * dt + 0.5 * a * dt * dt
    mid = psi + 0.5 * turn
    dx = np.where(small, distance * np.cos(mid), dx)
    dy = np.where(small, distance * np.sin(mid), dy)
    return x + dx, y + dy, psi_new, v_new


def _ctra_run(state, params: VehicleParams, b, dt, s, keep_path: bool):
    dt = require_finite("dt", dt)
    if dt <= 0.0:
        raise InvalidParameterError(f"dt must be > 0 s, got {dt!r}", field="dt", limit="> 0", value=dt)
    starts, b, s = validate_inputs(state, params, b, s, check_admissible=False)
    x, y, psi, v = (starts[:, i].copy() for i in range(4))
    a = b * params.a_max
    friction = params.a_max * np.sqrt(np.maximum(0.0, 1.0 - b * b))
    remaining = -v / a
    path = [np.stack([x, y, psi, v, np.zeros_like(v)], axis=1)] if keep_path else None
    while np.any(remaining > 0.0):
        step = np.clip(remaining, 0.0, dt)
        with np.errstate(divide="ignore", invalid="ignore"):
            omega = s * np.minimum(np.where(v > 0, friction / v, 0.0), v / params.r_turn)
        x, y, psi, v = _ctra_step(x, y, psi, v, omega, a, step)
        v = np.where(remaining <= dt, 0.0, v)  # the shortened last step lands exactly on v = 0
        remaining = remaining - step
        if keep_path:
            path.append(np.stack([x, y, psi, v, np.where(remaining > 0, omega, 0.0)], axis=1))
    final = np.stack([x, y, psi, v, np.zeros_like(v)], axis=1)
    return final, (np.stack(path, axis=1) if keep_path else None)


def ctra_stop_states(state, params: VehicleParams, b, dt: float, s=1) -> np.ndarray:
    """Stop states ``(N, 5)`` of CTRA stepping with step ``dt`` [s], vectorized over b (and s)."""
    return _ctra_run(state, params, b, dt, s, keep_path=False)[0]


def ctra_trajectories(state, params: VehicleParams, b, dt: float, s=1) -> np.ndarray:
    """CTRA paths ``(N, K, 5)`` at t_k = min(k dt, t_stop) (rows that stopped early repeat their stop state).

    The yaw rate column is the rate applied in the step that ends at t_k.
    """
    return _ctra_run(state, params, b, dt, s, keep_path=True)[1]


@njit(error_model="numpy")
def _ctra_stop_kernel(starts, b, s, a_max, r_turn, dt):
    """Return the loop of :func:`_ctra_run` compiled, one row at a time (the same step rule, the same last step)."""
    n = starts.shape[0]
    out = np.zeros((n, 5))
    for i in range(n):
        x, y, psi, v = starts[i, 0], starts[i, 1], starts[i, 2], starts[i, 3]
        a = b[i] * a_max
        friction = a_max * math.sqrt(max(0.0, 1.0 - b[i] * b[i]))
        remaining = -v / a
        c0, s0 = math.cos(psi), math.sin(psi)  # carried from step to step: one cos and sin per step
        while remaining > 0.0:
            step = min(remaining, dt)
            omega = s[i] * min(friction / v if v > 0.0 else 0.0, v / r_turn)
            turn = omega * step
            psi_new = psi + turn
            v_new = v + a * step
            c1, s1 = math.cos(psi_new), math.sin(psi_new)
            if abs(turn) < _SMALL_TURN:
                distance = v * step + 0.5 * a * step * step
                mid = psi + 0.5 * turn
                x += distance * math.cos(mid)
                y += distance * math.sin(mid)
            else:
                x += (v_new * omega * s1 + a * c1 - v * omega * s0 - a * c0) / (omega * omega)
                y += (-v_new * omega * c1 + a * s1 + v * omega * c0 - a * s0) / (omega * omega)
            psi, c0, s0 = psi_new, c1, s1
            v = 0.0 if remaining <= dt else v_new
            remaining -= step
        out[i, 0], out[i, 1], out[i, 2] = x, y, psi
    return out


def ctra_stop_states_compiled(state, params: VehicleParams, b, dt: float, s=1) -> np.ndarray:
    """:func:`ctra_stop_states` with the time stepping compiled (numba): the honest baseline of Table II."""
    dt = require_finite("dt", dt)
    if dt <= 0.0:
        raise InvalidParameterError(f"dt must be > 0 s, got {dt!r}", field="dt", limit="> 0", value=dt)
    starts, b, s = validate_inputs(state, params, b, s, check_admissible=False)
    return _ctra_stop_kernel(
        np.ascontiguousarray(starts),
        np.ascontiguousarray(b),
        np.ascontiguousarray(s, dtype=float),
        float(params.a_max),
        float(params.r_turn),
        float(dt),
    )
