"""Closed-form braking primitives: the Basic and Extended Model (Terhar & Icking), CTRA, braking areas.

Depends on numpy and numba (compiled piece kernels), and shapely for :func:`braking_area`'s polygons.
Units: m, s, rad, m/s, m/s^2, rad/s.
"""

from .basic import basic_primitive, basic_stop_states, basic_trajectories
from .braking_area import BrakingArea, braking_area
from .ctra import ctra_stop_states, ctra_trajectories
from .errors import (
    FailsafeError,
    InadmissibleStartError,
    InvalidParameterError,
    InvalidStateError,
    MissingExtraError,
    PrimitiveError,
    import_extra,
)
from .extended import (
    LIMIT_TOLERANCE,
    MIN_SPEED,
    T_RULES,
    ExtendedActions,
    extended_kinds,
    extended_primitive,
    extended_states,
    extended_stop_states,
    extended_trajectories,
    is_admissible,
)
from .params import PRESET_NAMES, UnknownPresetError, VehicleParams
from .primitive import Primitive
from .state import State

__all__ = [
    "LIMIT_TOLERANCE",
    "T_RULES",
    "MIN_SPEED",
    "PRESET_NAMES",
    "BrakingArea",
    "ExtendedActions",
    "FailsafeError",
    "InadmissibleStartError",
    "InvalidParameterError",
    "InvalidStateError",
    "MissingExtraError",
    "Primitive",
    "PrimitiveError",
    "State",
    "UnknownPresetError",
    "VehicleParams",
    "basic_primitive",
    "basic_stop_states",
    "basic_trajectories",
    "braking_area",
    "ctra_stop_states",
    "ctra_trajectories",
    "extended_kinds",
    "extended_primitive",
    "extended_states",
    "extended_stop_states",
    "extended_trajectories",
    "import_extra",
    "is_admissible",
]
