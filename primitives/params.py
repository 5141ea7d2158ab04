"""Vehicle parameters of the braking models and presets for CommonRoad vehicles 1-3."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from .errors import InvalidParameterError, require_positive

GRAVITY = 9.81  # [m/s^2], the value CommonRoad's vehicle models use

# Values read from commonroad-vehicle-models 3.0.2 (module ``vehiclemodels``, parameters_vehicle1..3), which
# restate the tables of Althoff, "CommonRoad: Vehicle Models" (shared/seeds/001_...), section "Parameters":
#   wheelbase      = a + b            (l_f + l_r, distance from the centre of gravity to the axles)
#   length, width  = l, w
#   steer_rate_max = steering.v_max  (0.4 rad/s for all three)
#   a_max          = tire.p_dy1 * g  (friction coefficient mu = 1.0489 times g: the friction circle radius;
#                                     longitudinal.a_max = 11.5 m/s^2 is the drive-train limit, not the tyres')
# r_turn is not in the CommonRoad tables.  Their steering limit (steering.max, 0.91-1.07 rad) would give
# L / tan(delta_max) = 1.9-2.3 m, far below any road car's turning circle (the kinematic small-angle model is
# not valid there).  We take 5.0 m for all three: compact cars have curb-to-curb turning circles of about
# 10-11 m (BMW gives 10.7 m for the 1/3 series), i.e. a radius of about 5.3 m at the outer wheel, which puts
# the path of the vehicle's centre at about 5 m.
_PRESETS: dict[str, dict[str, float]] = {
    # CommonRoad vehicle 1
    "ford_escort": {
        "a_max": 1.0489 * GRAVITY,
        "r_turn": 5.0,
        "wheelbase": 0.88392 + 1.50876,  # a + b = 2.39268 m
        "steer_rate_max": 0.4,
        "length": 4.298,
        "width": 1.674,
    },
    # CommonRoad vehicle 2
    "bmw_320i": {
        "a_max": 1.0489 * GRAVITY,
        "r_turn": 5.0,
        "wheelbase": 1.156195706 + 1.422717094,  # a + b = 2.5789128 m
        "steer_rate_max": 0.4,
        "length": 4.508,
        "width": 1.61,
    },
    # CommonRoad vehicle 3
    "vw_vanagon": {
        "a_max": 1.0489 * GRAVITY,
        "r_turn": 5.0,
        "wheelbase": 1.1507916024 + 1.3211363976,  # a + b = 2.471928 m
        "steer_rate_max": 0.4,
        "length": 4.569,
        "width": 1.844,
    },
}

PRESET_NAMES: tuple[str, ...] = tuple(_PRESETS)

# Accepted ranges: generous bounds around road vehicles (a kart to a truck on any surface).  They are the one
# source of the vehicle limits: the scenario format (scenarios/format.py), its published JSON Schema and the
# HTTP API take them from here.  steer_rate_max may be huge: it approximates the Basic Model's unlimited
# steering rate.
VEHICLE_RANGES: dict[str, tuple[float, float]] = {
    "a_max": (0.1, 50.0),
    "r_turn": (0.5, 100.0),
    "wheelbase": (0.3, 20.0),
    "steer_rate_max": (1e-3, 1e9),
    "length": (0.3, 30.0),
    "width": (0.2, 5.0),
}
VEHICLE_UNITS: dict[str, str] = {
    "a_max": "m/s^2",
    "r_turn": "m",
    "wheelbase": "m",
    "steer_rate_max": "rad/s",
    "length": "m",
    "width": "m",
}


class UnknownPresetError(InvalidParameterError):
    """The preset name is not one of :data:`PRESET_NAMES` (the only class of this error: scenarios raise it too)."""


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """Parameters of the Basic and Extended braking models.

    Attributes
    ----------
    a_max : float, [m/s^2]
        Maximum admissible acceleration magnitude (radius of the friction circle, the paper's a-hat).
    r_turn : float, [m]
        Minimum turning radius of the reference point.
    wheelbase : float, [m]
        Wheelbase L; curvature is kappa = delta / L (small-angle kinematic single track).
    steer_rate_max : float, [rad/s]
        Maximum steering-angle rate (the paper's delta-hat); the curvature rate is at most steer_rate_max / L.
    length, width : float, [m]
        Footprint of the vehicle body (a rectangle centred on the reference point).
    """

    a_max: float
    r_turn: float
    wheelbase: float
    steer_rate_max: float
    length: float = 4.5
    width: float = 1.8

    def __post_init__(self) -> None:
        for name, unit in VEHICLE_UNITS.items():
            value = require_positive(name, getattr(self, name), unit)
            lo, hi = VEHICLE_RANGES[name]
            if not lo <= value <= hi:  # far outside any road vehicle: a unit mistake, and numerically unsafe
                raise InvalidParameterError(
                    f"{name} must be in [{lo:g}, {hi:g}] {unit}, got {value!r}",
                    field=name,
                    limit=f"[{lo:g}, {hi:g}]",
                    value=value,
                )
            object.__setattr__(self, name, value)

    @property
    def curvature_rate_max(self) -> float:
        """Maximum curvature rate rho = steer_rate_max / wheelbase, [1/(m s)]."""
        return self.steer_rate_max / self.wheelbase

    @classmethod
    def preset(cls, name: str, **overrides: float) -> VehicleParams:
        """Return the preset ``name`` (see :data:`PRESET_NAMES`), with optional field overrides."""
        try:
            values = dict(_PRESETS[name])
        except (KeyError, TypeError):
            raise UnknownPresetError(
                f"preset must be one of {', '.join(map(repr, PRESET_NAMES))}, got {name!r}",
                field="preset",
                limit=list(PRESET_NAMES),
                value=name,
            ) from None
        unknown = sorted(set(overrides) - set(values))
        if unknown:
            raise InvalidParameterError(
                f"{unknown[0]}: unknown VehicleParams field(s) {unknown}; valid fields: {', '.join(values)}",
                field=unknown[0],
                limit=list(values),
                value=overrides[unknown[0]],
            )
        values.update(overrides)
        return cls(**values)

    def to_dict(self) -> dict[str, float]:
        """Return the fields as a plain dict (JSON-ready)."""
        return asdict(self)

    def friction_yaw_limit(self, b: float) -> float:
        """Largest admissible |yaw_rate| * v for braking factor ``b``: a_max * sqrt(1 - b^2), [m/s^2]."""
        return self.a_max * math.sqrt(max(0.0, 1.0 - b * b))
