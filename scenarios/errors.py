"""Error types of the scenarios package.

Every error is rooted at :class:`ScenarioError`, a subclass of the project's root
:class:`~primitives.FailsafeError` (a ``ValueError``).  Messages start with the field path
(``obstacles[2].shape.radius``), then say the limit and the offending value, e.g.
``obstacles[2].shape.radius must be > 0 m, got -1.0``.
"""

from __future__ import annotations

from typing import Any

from primitives.errors import FailsafeError
from primitives.params import UnknownPresetError  # the one class; re-exported here for scenario readers


class ScenarioError(FailsafeError):
    """Root of all errors raised for bad scenario data (files, dicts or dataclass arguments).

    Parameters
    ----------
    message : str
        The message, starting with the field path.
    path : str, optional
        Field path of the offending value (``""`` for the whole document), e.g. ``obstacles[2].shape.radius``;
        stored as :attr:`~primitives.FailsafeError.field`.
    limit, value : object, optional
        The violated limit and the offending value (see :class:`~primitives.FailsafeError`).
    """

    def __init__(self, message: str, path: str = "", *, limit: Any = None, value: Any = None) -> None:
        super().__init__(message, field=path, limit=limit, value=value)


class MissingFieldError(ScenarioError):
    """A required field is absent."""


class UnknownFieldError(ScenarioError):
    """A field name is not part of the format (typos are not silently ignored)."""


class InvalidValueError(ScenarioError):
    """A value has the wrong type, is NaN or infinite, or is outside its range (e.g. a negative size)."""


class UnknownShapeError(ScenarioError):
    """A shape ``type`` is not one of ``rectangle``, ``circle``, ``polygon``."""


class InvalidGeometryError(ScenarioError):
    """A polygon is degenerate (too few points, zero area) or invalid (self-intersecting)."""


class TimeOrderError(ScenarioError):
    """Obstacle state times are not strictly increasing."""


class DuplicateIdError(ScenarioError):
    """Two obstacles share an id."""


class FormatVersionError(ScenarioError):
    """The file declares a ``format_version`` this reader does not understand."""


class FileFormatError(ScenarioError):
    """A file cannot be read: unknown extension, not JSON, not CommonRoad XML."""


__all__ = [
    "DuplicateIdError",
    "FileFormatError",
    "FormatVersionError",
    "InvalidGeometryError",
    "InvalidValueError",
    "MissingFieldError",
    "ScenarioError",
    "TimeOrderError",
    "UnknownFieldError",
    "UnknownPresetError",
    "UnknownShapeError",
]
