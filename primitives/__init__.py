"""Closed-form braking primitives: the Basic and the Extended Model (Terhar & Icking), CTRA, braking areas.

Depends only on numpy and scipy (shapely for :func:`braking_area`'s polygons).
Units: m, s, rad, m/s, m/s^2, rad/s.
"""

from .errors import InadmissibleStartError, InvalidParameterError, InvalidStateError, PrimitiveError
from .params import PRESET_NAMES, UnknownPresetError, VehicleParams
from .state import State

__all__ = [
    "PRESET_NAMES",
    "InadmissibleStartError",
    "InvalidParameterError",
    "InvalidStateError",
    "PrimitiveError",
    "State",
    "UnknownPresetError",
    "VehicleParams",
]
