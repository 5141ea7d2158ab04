"""The project's one error root, and the error types of the primitives package.

:class:`FailsafeError` is the root of every error the project raises for bad input (primitives, scenarios,
planner options, collision and validation input, batch settings). It is a ``ValueError`` subclass, so callers
that only know ``ValueError`` still catch it. It lives here because ``primitives`` is the bottom of the import
graph (``server``/CLI -> ``planner`` -> {``primitives``, ``scenarios``}); every package re-exports it.
Messages name the field, the limit and the value; the same three are attributes, so the CLI and the server
build their messages and 422 bodies from them instead of parsing the text.
"""

from __future__ import annotations

import math
from typing import Any


class FailsafeError(ValueError):
    """Root of every error the project raises for bad input.

    Parameters
    ----------
    message : str
        The whole human-readable message; by convention it starts with the field path.
    field : str, optional
        Dotted path of the offending value (``obstacles[2].shape.radius``, ``options.budget_ms``); ``""`` for
        the whole input.
    limit : object, optional
        The limit that was violated (a number, a range text such as ``"> 0"``, a list of allowed names), or
        None when the error is not about a limit (a missing field, a malformed file).
    value : object, optional
        The offending value, or None.

    Attributes
    ----------
    field, limit, value
        As given.
    """

    def __init__(self, message: str, *, field: str = "", limit: Any = None, value: Any = None) -> None:
        super().__init__(message)
        self.field = field
        self.limit = limit
        self.value = value

    def __reduce__(self) -> tuple[Any, ...]:
        # Rebuilt from the message and the attributes, whatever the subclass's constructor takes: errors cross
        # process boundaries (worker pools) intact.
        return (_restore, (type(self), str(self), dict(self.__dict__)))

    @property
    def path(self) -> str:
        """The field path (an alias of :attr:`field`)."""
        return self.field

    def under(self, prefix: str) -> FailsafeError:
        """Return the same kind of error with ``prefix`` prepended to the field path and the message.

        The code that builds a nested value (``obstacles[2].shape``) only knows the inner field names of
        what it calls; it re-raises with the full path so that the message points into the input.
        """
        if not prefix:
            return self
        field = f"{prefix}.{self.field}" if self.field else prefix
        message = str(self)
        if self.field and message.startswith(self.field):
            message = field + message[len(self.field) :]
        else:
            message = f"{prefix}: {message}"
        error = type(self).__new__(type(self))
        FailsafeError.__init__(error, message, field=field, limit=self.limit, value=self.value)
        return error


def _restore(kind: type[FailsafeError], message: str, state: dict[str, Any]) -> FailsafeError:
    error = kind.__new__(kind)
    ValueError.__init__(error, message)
    error.__dict__.update(state)
    return error


class MissingExtraError(FailsafeError):
    """A feature needs an optional extra that is not installed.

    ``field`` names the feature, ``limit`` the extra (``pip install 'failsafe[<extra>]'``).
    """

    def __init__(self, feature: str, extra: str, module: str) -> None:
        super().__init__(
            f"{feature} needs the optional extra {extra!r} (module {module!r} is not installed): "
            f"pip install 'failsafe[{extra}]'",
            field=feature,
            limit=extra,
            value=module,
        )
        self.extra = extra


def import_extra(module: str, extra: str, feature: str) -> Any:
    """Import and return ``module``, or raise :class:`MissingExtraError` naming the extra that installs it.

    Parameters
    ----------
    module : str
        The module to import (``"matplotlib.pyplot"``, ``"commonroad"``, ``"distributed"``).
    extra : str
        The optional extra of ``failsafe`` that installs it (``"plot"``, ``"commonroad"``, ``"dask"``).
    feature : str
        What needs it, for the message (``"--plot"``, ``"CommonRoad XML"``, ``"the Dask backend"``).
    """
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingExtraError(feature, extra, module.partition(".")[0]) from None


class PrimitiveError(FailsafeError):
    """Root of all errors raised for bad input to the braking models."""


class InvalidParameterError(PrimitiveError):
    """A vehicle parameter or model input (b, s, chords, dt) is out of its range."""


class InvalidStateError(PrimitiveError):
    """A start state is not finite or has a non-positive speed."""


class InadmissibleStartError(PrimitiveError):
    """A start state is outside the stable region for the requested (b, s)."""


def require_finite(name: str, value: float, error: type[PrimitiveError] = InvalidParameterError) -> float:
    """Return ``value`` as float or raise ``error`` naming ``name`` when it is not a finite number."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise error(f"{name} must be a finite number, got {value!r}", field=name, limit="finite", value=value) from None
    if not math.isfinite(number):
        raise error(f"{name} must be finite, got {number!r}", field=name, limit="finite", value=number)
    return number


def require_positive(name: str, value: float, unit: str = "") -> float:
    """Return ``value`` as float or raise when it is not finite or not > 0."""
    value = require_finite(name, value)
    if value <= 0.0:
        raise InvalidParameterError(
            f"{name} must be > 0{(' ' + unit) if unit else ''}, got {value!r}", field=name, limit="> 0", value=value
        )
    return value
