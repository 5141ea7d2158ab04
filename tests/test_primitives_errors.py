"""Bad input raises PrimitiveError subclasses (all ValueError) whose messages name the field / limit.

Pinned message words (loosely): "b" for the braking factor, "s" for the direction, "chords", "dt", "v" for
the speed, "yaw_rate" plus "friction" or "turning radius" for an inadmissible start.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import reference_models as rm

from primitives import (
    FailsafeError,
    InadmissibleStartError,
    InvalidParameterError,
    InvalidStateError,
    PrimitiveError,
    State,
    VehicleParams,
    basic_primitive,
    basic_stop_states,
    ctra_stop_states,
    extended_primitive,
    extended_stop_states,
    extended_trajectories,
    is_admissible,
)

BMW = VehicleParams.preset("bmw_320i")
START = State(0.0, 0.0, 0.0, 10.0, 0.0)


def test_hierarchy():
    for err in (InadmissibleStartError, InvalidParameterError, InvalidStateError):
        assert issubclass(err, PrimitiveError) and issubclass(err, ValueError)


BAD_B = [0.0, 0.3, -1.5, -1.0000001, math.nan, math.inf, -math.inf]
BAD_S = [0, 2, -2, 0.5, math.nan]


@pytest.mark.parametrize("b", BAD_B)
def test_bad_b(b):
    for call in (
        lambda: extended_primitive(START, BMW, b, 1),
        lambda: basic_primitive(START, BMW, b),
        lambda: extended_stop_states(START, BMW, [-0.5, b], 1),
        lambda: extended_trajectories(START, BMW, [b], 1, n_samples=5),
        lambda: basic_stop_states(START, BMW, [b]),
        lambda: ctra_stop_states(START, BMW, [b], 0.01),
        lambda: is_admissible(START, BMW, [b], 1),
    ):
        with pytest.raises(InvalidParameterError, match=r"\bb\b") as info:
            call()
        assert isinstance(info.value, ValueError)


@pytest.mark.parametrize("s", BAD_S)
def test_bad_s(s):
    for call in (
        lambda: extended_primitive(START, BMW, -0.5, s),
        lambda: basic_primitive(START, BMW, -0.5, s),
        lambda: extended_stop_states(START, BMW, -0.5, [1, s]),
    ):
        with pytest.raises(InvalidParameterError, match=r"\bs\b"):
            call()


@pytest.mark.parametrize("chords", [0, -3, 1.5, math.nan])
def test_bad_chords(chords):
    with pytest.raises(InvalidParameterError, match=r"chords"):
        extended_primitive(START, BMW, -0.5, 1, chords=chords, t_rule="chord")
    with pytest.raises(InvalidParameterError, match=r"chords"):
        extended_stop_states(START, BMW, [-0.5], 1, chords=chords, t_rule="chord")


def test_t_rule_and_chords():
    with pytest.raises(InvalidParameterError, match=r"t_rule must be one of 'exact', 'chord', got 'fresnel'"):
        extended_primitive(START, BMW, -0.5, 1, t_rule="fresnel")
    with pytest.raises(InvalidParameterError, match=r"chords applies only to t_rule='chord'.*chords=2"):
        extended_stop_states(START, BMW, [-0.5], 1, chords=2, t_rule="exact")
    # the contract's chords= argument alone still selects the paper's linearization, with a warning
    with pytest.warns(DeprecationWarning, match=r"t_rule='chord'"):
        p = extended_primitive(START, BMW, -0.5, 1, chords=1)
    assert (p.t_rule, p.chords) == ("chord", 1)
    q = extended_primitive(START, BMW, -0.5, 1)
    assert (q.t_rule, q.chords) == ("exact", None)


@pytest.mark.parametrize("dt", [0.0, -0.01, math.nan, math.inf])
def test_bad_dt(dt):
    with pytest.raises(InvalidParameterError, match=r"dt"):
        ctra_stop_states(START, BMW, [-0.5], dt)


def test_bad_state():
    for field in ("x", "y", "psi", "v", "yaw_rate"):
        for bad in (math.nan, math.inf, -math.inf):
            with pytest.raises(InvalidStateError, match=field):
                State(**{**dict(x=0.0, y=0.0, psi=0.0, v=10.0, yaw_rate=0.0), field: bad})
    with pytest.raises(InvalidStateError, match=r"\bv\b"):
        State(0.0, 0.0, 0.0, -1.0, 0.0)
    stopped = State(0.0, 0.0, 0.0, 0.0, 0.0)  # a valid state, but no primitive starts from it
    for call in (
        lambda: extended_primitive(stopped, BMW, -0.5, 1),
        lambda: basic_primitive(stopped, BMW, -0.5),
        lambda: extended_stop_states(stopped, BMW, [-0.5], 1),
        lambda: is_admissible(stopped, BMW, -0.5, 1),
    ):
        with pytest.raises(InvalidStateError, match=r"\bv\b"):
            call()


def test_bad_vehicle_params():
    for field in ("a_max", "r_turn", "wheelbase", "steer_rate_max"):
        for bad in (0.0, -1.0, math.nan, math.inf):
            with pytest.raises(InvalidParameterError, match=field):
                VehicleParams.preset("bmw_320i", **{field: bad})


@pytest.mark.parametrize("s", [1, -1])
@pytest.mark.parametrize("sign", [1, -1])
def test_inadmissible_start_yaw_rate(s, sign):
    b = -0.8
    v_fast, v_slow = 15.0, 2.0  # friction binds at 15 m/s, the turning radius at 2 m/s
    for v0, word in ((v_fast, "friction"), (v_slow, "turning radius")):
        limit = rm.yaw_limit(BMW, b, v0, 1.0)
        # on the limit and within the 1e-9 relative tolerance: accepted
        for frac in (1.0, 1.0 + 5e-10):
            st = State(0.0, 0.0, 0.0, v0, sign * frac * limit)
            assert is_admissible(st, BMW, b, s).all()
            assert extended_primitive(st, BMW, b, s).stop_state.v == 0.0
        for frac in (1.0 + 1e-8, 1.5):
            st = State(0.0, 0.0, 0.0, v0, sign * frac * limit)
            assert not is_admissible(st, BMW, b, s).any()
            with pytest.raises(InadmissibleStartError, match=rf"(?s)yaw_rate.*{word}|{word}.*yaw_rate") as info:
                extended_primitive(st, BMW, b, s)
            assert isinstance(info.value, ValueError)
            with pytest.raises(InadmissibleStartError):
                extended_stop_states(st, BMW, [b], [s])


def test_straight_braking_needs_zero_yaw_rate():
    st = State(0.0, 0.0, 0.0, 10.0, 1e-3)
    assert not is_admissible(st, BMW, -1.0, 1).any()
    with pytest.raises(InadmissibleStartError, match=r"yaw_rate"):
        extended_primitive(st, BMW, -1.0, 1)
    assert extended_primitive(State(0.0, 0.0, 0.0, 10.0, 0.0), BMW, -1.0, 1).kind == "straight"


def test_is_admissible_matches_reference_over_a_grid():
    rng = np.random.default_rng(99)
    for _ in range(60):
        v0 = float(rng.uniform(0.5, 40))
        b = rng.uniform(-1.0, -0.01, 20)
        s = rng.choice([1, -1], 20)
        limit = rm.yaw_limit(BMW, -0.5, v0, 1.0)
        yaw = float(rng.uniform(-2, 2)) * limit
        st = State(0.0, 0.0, 0.0, v0, yaw)
        got = is_admissible(st, BMW, b, s)
        ref = [rm.reference_admissible(st, BMW, float(bi), int(si)) for bi, si in zip(b, s, strict=True)]
        np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize(
    ("call", "field", "limit", "value"),
    [
        (lambda: extended_primitive(START, BMW, 0.3, 1), "b", "[-1, 0)", 0.3),
        (lambda: extended_primitive(START, BMW, -0.5, 2), "s", [1, -1], 2.0),
        (lambda: extended_primitive(START, BMW, -0.5, 1, chords=0), "chords", "[1, 4096]", 0),
        (lambda: State(0.0, 0.0, 0.0, -1.0, 0.0), "v", ">= 0", -1.0),
        (lambda: State(0.0, math.nan, 0.0, 1.0, 0.0), "y", "finite", None),
        (lambda: VehicleParams.preset("bmw_320i", wheelbase=0.2), "wheelbase", "[0.3, 20]", 0.2),
        (lambda: VehicleParams.preset("trabant"), "preset", ["ford_escort", "bmw_320i", "vw_vanagon"], "trabant"),
        (lambda: ctra_stop_states(START, BMW, [-0.5], -0.01), "dt", "> 0", -0.01),
        (lambda: extended_primitive(State(0.0, 0.0, 0.0, 15.0, 3.0), BMW, -0.8, 1), "state.yaw_rate", None, 3.0),
    ],
)
def test_errors_carry_field_limit_and_value(call, field, limit, value):
    """The CLI and the server build their messages and 422 bodies from these attributes, not from the text."""
    with pytest.raises(FailsafeError) as info:
        call()
    error = info.value
    assert error.field == field and str(error).startswith(field)
    if limit is not None:
        assert error.limit == limit
    else:
        assert "friction limit" in error.limit
    if value is not None:
        assert error.value == value
    else:
        assert math.isnan(error.value)
    nested = error.under("vehicle")
    assert nested.field == f"vehicle.{field}" and str(nested).startswith(f"vehicle.{field}")
    assert type(nested) is type(error) and nested.limit == error.limit
