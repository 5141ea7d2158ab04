"""Error types of the primitives package.

Every error is a ``ValueError`` subclass, so callers that only know ``ValueError`` still catch it.
Messages name the field, the limit and the value.
"""

from __future__ import annotations

import math


class PrimitiveError(ValueError):
    """Root of all errors raised for bad input to the braking models."""


class InvalidParameterError(PrimitiveError):
    """A vehicle parameter or model input (b, s, chords, dt) is out of its range."""


class InvalidStateError(PrimitiveError):
    """A start state is not finite or has a non-positive speed."""


class InadmissibleStartError(PrimitiveError):
    """A start state is outside the stable region for the requested (b, s)."""


def require_finite(name: str, value: float, error: type[PrimitiveError] = InvalidParameterError) -> float:
    """Return ``value`` as float or raise ``error`` naming ``name`` when it is NaN or infinite."""
    value = float(value)
    if not math.isfinite(value):
        raise error(f"{name} must be finite, got {value!r}")
    return value


def require_positive(name: str, value: float, unit: str = "") -> float:
    """Return ``value`` as float or raise when it is not finite or not > 0."""
    value = require_finite(name, value)
    if value <= 0.0:
        raise InvalidParameterError(f"{name} must be > 0{(' ' + unit) if unit else ''}, got {value!r}")
    return value
