"""The vehicle state shared by all models: position, heading, speed and yaw rate."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InvalidStateError, require_finite


@dataclass(frozen=True, slots=True)
class State:
    """Planar vehicle state at the reference point.

    Attributes
    ----------
    x, y : float, [m]
        Position of the reference point.
    psi : float, [rad]
        Heading (yaw angle), counter-clockwise from the x axis.
    v : float, [m/s]
        Speed, >= 0.  A braking primitive needs v > 0; v == 0 is a stop state.
    yaw_rate : float, [rad/s]
        Yaw rate, positive counter-clockwise (left).
    """

    x: float = 0.0
    y: float = 0.0
    psi: float = 0.0
    v: float = 0.0
    yaw_rate: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x", "y", "psi", "v", "yaw_rate"):
            object.__setattr__(self, name, require_finite(name, getattr(self, name), InvalidStateError))
        if self.v < 0.0:
            raise InvalidStateError(f"v must be >= 0 m/s, got {self.v!r}", field="v", limit=">= 0", value=self.v)

    def as_array(self) -> np.ndarray:
        """Return ``(5,)`` ndarray ``[x, y, psi, v, yaw_rate]``."""
        return np.array([self.x, self.y, self.psi, self.v, self.yaw_rate], dtype=float)

    @classmethod
    def from_array(cls, row) -> State:
        """Build a state from a sequence ``[x, y, psi, v, yaw_rate]``."""
        x, y, psi, v, yaw_rate = (float(value) for value in row)
        return cls(x, y, psi, v, yaw_rate)
