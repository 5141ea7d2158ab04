"""Error types of the scenarios package.

Every error is a ``ValueError`` subclass rooted at :class:`ScenarioError`, so callers that only know
``ValueError`` still catch it.  Messages start with the field path (``obstacles[2].shape.radius``), then say
the limit and the offending value, e.g. ``obstacles[2].shape.radius must be > 0 m, got -1.0``.
"""

from __future__ import annotations


class ScenarioError(ValueError):
    """Root of all errors raised for bad scenario data (files, dicts or dataclass arguments).

    Attributes
    ----------
    path : str
        Field path of the offending value (``""`` for the whole document), e.g. ``obstacles[2].shape.radius``.
    """

    def __init__(self, message: str, path: str = "") -> None:
        super().__init__(message)
        self.path = path

    def under(self, prefix: str) -> ScenarioError:
        """Return the same kind of error with ``prefix`` prepended to the path and the message.

        The dataclasses only know their own field names (``radius``); the code that builds a nested value
        (``obstacles[2].shape``) re-raises with the full path so the message points into the file.
        """
        if not prefix:
            return self
        path = f"{prefix}.{self.path}" if self.path else prefix
        message = str(self)
        if self.path and message.startswith(self.path):
            message = path + message[len(self.path) :]
        else:
            message = f"{prefix}: {message}"
        return type(self)(message, path)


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


class UnknownPresetError(ScenarioError):
    """A vehicle preset name is not one of :data:`primitives.PRESET_NAMES`."""


class FormatVersionError(ScenarioError):
    """The file declares a ``format_version`` this reader does not understand."""


class FileFormatError(ScenarioError):
    """A file cannot be read: unknown extension, not JSON, not CommonRoad XML, commonroad-io missing."""
