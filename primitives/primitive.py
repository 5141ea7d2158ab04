"""One braking primitive: a closed-form trajectory from a start state to the stop (or truncated before it)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InvalidParameterError, require_finite
from .params import VehicleParams
from .pieces import PieceTable
from .state import State


@dataclass(frozen=True, eq=False)
class Primitive:
    """A braking primitive of the Basic or Extended Model.

    Attributes
    ----------
    kind : str
        Trajectory type "A".."I" (paper Section IV-B), or "straight" for b = -1.
    t_stop : float, [s]
        Time from the start to standstill, -v0 / (b a_max).
    t_end : float, [s]
        End of this primitive: t_stop, or earlier for a truncated primitive.
    segments : tuple of (name, t_start, t_end)
        The T (steering at the rate limit), F (friction circle) and R (turning radius) stretches covering
        [0, t_stop] in order; zero-length stretches are left out.
    start : State;  params : VehicleParams;  b : float;  s : int
    chords : int or None
        Chords per T stretch part under the chord rule; None under the exact rule (and for the Basic Model).
    t_rule : str
        "exact" (T stretches at exactly the steering-rate limit) or "chord" (the paper's linearization).
    """

    kind: str
    t_stop: float
    segments: tuple[tuple[str, float, float], ...]
    start: State
    params: VehicleParams
    b: float
    s: int
    chords: int | None
    _table: PieceTable
    t_end: float | None = None
    t_rule: str = "exact"

    def __post_init__(self) -> None:
        if self.t_end is None:
            object.__setattr__(self, "t_end", self.t_stop)

    def states(self, t) -> np.ndarray:
        """States at times ``t`` [s] (clipped to [0, t_end]) as ``(len(t), 5)`` ndarray x, y, psi, v, yaw_rate.

        psi is continuous (not wrapped to (-pi, pi]); yaw_rate is d psi / dt of the model.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if t.ndim != 1:
            raise InvalidParameterError(f"t must be a scalar or a 1-D array, got shape {t.shape}", field="t")
        if not np.all(np.isfinite(t)):
            raise InvalidParameterError("t must be finite", field="t", limit="finite")
        return self._table.states(np.minimum(t, self.t_end)[None, :])[0]

    def state_at(self, t: float) -> State:
        """Return the state at time ``t`` [s] (clipped to [0, t_end])."""
        return State.from_array(self.states([require_finite("t", t)])[0])

    @property
    def stop_state(self) -> State:
        """The state at standstill (v = 0, yaw_rate = 0), also for a truncated primitive."""
        return State.from_array(self._table.stop_states()[0])

    @property
    def end_state(self) -> State:
        """The state at ``t_end``: the stop state, or the state where a truncated primitive ends."""
        return self.state_at(self.t_end)

    def truncated(self, t_end: float) -> Primitive:
        """Return this primitive ending at ``t_end`` [s] (0 < t_end <= t_stop); its ``end_state`` starts the next."""
        t_end = require_finite("t_end", t_end)
        if not 0.0 < t_end <= self.t_stop:
            raise InvalidParameterError(
                f"t_end must be in (0, t_stop = {self.t_stop!r}] s, got {t_end!r}",
                field="t_end",
                limit=f"(0, {self.t_stop!r}]",
                value=t_end,
            )
        return Primitive(
            self.kind,
            self.t_stop,
            self.segments,
            self.start,
            self.params,
            self.b,
            self.s,
            self.chords,
            self._table,
            t_end,
            self.t_rule,
        )

    def sample(self, dt: float) -> np.ndarray:
        """States every ``dt`` [s] from 0, always including ``t_end``: ``(K, 5)`` ndarray."""
        dt = require_finite("dt", dt)
        if dt <= 0.0:
            raise InvalidParameterError(f"dt must be > 0 s, got {dt!r}", field="dt", limit="> 0", value=dt)
        t = np.arange(0.0, self.t_end, dt)
        return self.states(np.append(t, self.t_end))

    def __repr__(self) -> str:
        names = "".join(name for name, _, _ in self.segments)
        return (
            f"Primitive(kind={self.kind!r}, segments={names!r}, b={self.b}, s={self.s}, "
            f"t_stop={self.t_stop:.4g}, t_end={self.t_end:.4g})"
        )
