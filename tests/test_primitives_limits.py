"""Inputs far outside any road vehicle are rejected with the range, not computed into inf or a GEOS error."""

from __future__ import annotations

import pytest

from primitives import (
    InvalidParameterError,
    InvalidStateError,
    State,
    VehicleParams,
    braking_area,
    extended_primitive,
)

BMW = VehicleParams.preset("bmw_320i")


@pytest.mark.parametrize(
    ("field", "value"), [("a_max", 1e-310), ("a_max", 1e3), ("r_turn", 1e-3), ("wheelbase", 1e4), ("width", 50.0)]
)
def test_vehicle_parameters_outside_physical_ranges_are_rejected(field, value):
    with pytest.raises(InvalidParameterError, match=rf"{field} must be in \[.*\] \S+, got {value!r}"):
        VehicleParams.preset("bmw_320i", **{field: value})


def test_a_denormal_speed_is_not_a_braking_start():
    with pytest.raises(InvalidStateError, match=r"state.v must be >= 1e-06 m/s"):
        extended_primitive(State(0, 0, 0, 1e-310, 0), BMW, -1.0, 1)
    assert extended_primitive(State(0, 0, 0, 1e-6, 0), BMW, -1.0, 1).t_stop > 0


def test_braking_area_rejects_braking_too_weak_to_outline():
    with pytest.raises(InvalidParameterError, match=r"b_max must be in \(-1, -0.05\], got -0.01"):
        braking_area(BMW, State(0, 0, 0, 15, 0), b_max=-0.01)
