"""The Basic Model (paper Section III-A, eqs. 1-22): a start without yaw rate and an unlimited steering rate.

The yaw rate jumps at t = 0 onto the friction circle, ``s a_max sqrt(1-b^2) / v`` (F, a logarithmic spiral),
until the turning radius takes over at v = sqrt(a_max r_turn sqrt(1-b^2)) (R, a circle) and holds to the stop.
"""

from __future__ import annotations

import numpy as np

from .errors import InadmissibleStartError, InvalidParameterError, InvalidStateError
from .extended import validate_inputs
from .params import VehicleParams
from .pieces import KIND_F, KIND_R, PieceTable, RowParams
from .primitive import Primitive
from .state import State


def basic_table(starts: np.ndarray, a_max, r_turn, b: np.ndarray, s: np.ndarray) -> tuple[PieceTable, np.ndarray]:
    """Piece table ``(N, 2)`` [F, R] and type code (2|8 = "E", 8 = "F", 0 = straight) of validated inputs.

    ``a_max`` [m/s^2] and ``r_turn`` [m] may be scalars or ``(N,)`` arrays (the braking area varies them).
    """
    n = starts.shape[0]
    a_max = np.broadcast_to(np.asarray(a_max, dtype=float), (n,))
    r_turn = np.broadcast_to(np.asarray(r_turn, dtype=float), (n,))
    v0 = starts[:, 3]
    a = b * a_max
    friction = a_max * np.sqrt(np.maximum(0.0, 1.0 - b * b))
    t_stop = -v0 / a
    straight = friction == 0.0
    t_fr = np.clip((np.sqrt(friction * r_turn) - v0) / a, 0.0, t_stop)  # paper eq. 6
    t_fr = np.where(straight, t_stop, t_fr)
    start = np.stack([np.zeros(n), t_fr], axis=1)
    duration = np.stack([t_fr, t_stop - t_fr], axis=1)
    kind = np.tile(np.array([KIND_F, KIND_R], dtype=np.int8), (n, 1))
    rows = RowParams(
        x0=starts[:, 0].copy(),
        y0=starts[:, 1].copy(),
        psi0=starts[:, 2].copy(),
        v0=v0.copy(),
        a=a,
        friction=friction,
        z=np.sqrt(np.maximum(0.0, 1.0 - b * b)) / b,
        r_turn=r_turn.copy(),
        s=s.astype(float),
    )
    zeros = np.zeros((n, 2))
    code = np.where(straight, 0, (t_fr > 0) * 2 + (t_stop > t_fr) * 8)
    return PieceTable(rows, kind, start, duration, zeros, zeros.copy()), code


def _validate_basic(state, params, b, s):
    starts, b, s = validate_inputs(state, params, b, s, check_admissible=False)
    bad = starts[:, 4] != 0.0
    if bad.any():
        value = float(starts[int(np.argmax(bad)), 4])
        raise InadmissibleStartError(
            f"state.yaw_rate must be 0 rad/s for the Basic Model (a start without yaw rate), got "
            f"{value!r}; use extended_primitive for a start with yaw rate",
            field="state.yaw_rate",
            limit=0.0,
            value=value,
        )
    return starts, b, s


def basic_primitive(state: State, params: VehicleParams, b: float, s: int = 1) -> Primitive:
    """Return the Basic Model's primitive from ``state`` (yaw_rate must be 0) to the stop.

    Parameters: ``b`` in [-1, 0) [-], ``s`` = +1 (left) or -1 (right).  ``params.steer_rate_max`` is not used
    (the Basic Model assumes an unlimited steering rate).  kind is "E" (F then R), "F" (R only: slow enough
    that the turning radius binds from the start) or "straight" (b = -1).
    """
    if not isinstance(state, State):
        raise InvalidStateError(f"state must be a State, got {type(state).__name__}", field="state")
    if np.ndim(b) or np.ndim(s):
        raise InvalidParameterError(
            "b and s must be scalars for basic_primitive; use basic_stop_states for arrays", field="b"
        )
    starts, b_arr, s_arr = _validate_basic(state, params, b, s)
    table, code = basic_table(starts, params.a_max, params.r_turn, b_arr, s_arr)
    t_stop = float(table.rows.t_stop[0])
    t_fr = float(table.start[0, 1])
    code = int(code[0])
    if code == 0:
        kind, segments = "straight", (("F", 0.0, t_stop),)
    elif code == 8:
        kind, segments = "F", (("R", 0.0, t_stop),)
    else:
        kind, segments = "E", (("F", 0.0, t_fr), ("R", t_fr, t_stop))
    return Primitive(
        kind=kind,
        t_stop=t_stop,
        segments=segments,
        start=state,
        params=params,
        b=float(b),
        s=int(s),
        chords=None,  # no T stretches
        _table=table,
    )


def basic_stop_states(state, params: VehicleParams, b, s=1) -> np.ndarray:
    """Stop states ``(N, 5)`` of the Basic Model for arrays of b and s (and starts ``(K, 5)``)."""
    starts, b, s = _validate_basic(state, params, b, s)
    return basic_table(starts, params.a_max, params.r_turn, b, s)[0].stop_states()


def basic_trajectories(state, params: VehicleParams, b, s=1, n_samples: int = 250) -> np.ndarray:
    """Sample Basic Model trajectories ``(N, n_samples, 5)``, each evenly on [0, its t_stop]."""
    if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) or n_samples < 2:
        raise InvalidParameterError(
            f"n_samples must be an integer >= 2, got {n_samples!r}", field="n_samples", limit=">= 2", value=n_samples
        )
    starts, b, s = _validate_basic(state, params, b, s)
    table, _ = basic_table(starts, params.a_max, params.r_turn, b, s)
    return table.states(table.rows.t_stop[:, None] * np.linspace(0.0, 1.0, int(n_samples))[None, :])
