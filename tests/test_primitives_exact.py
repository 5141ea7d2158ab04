"""The exact T rule (the default): closed forms against an independent integration, recursion and the limits.

Under t_rule="exact" a T stretch steers at exactly rho = steer_rate_max / wheelbase: the curvature is linear in
time, the yaw rate quadratic and the heading cubic.  The references (tests/reference_models.py: solve_ivp of
x, y, psi and a Gauss-Legendre quadrature, both written from the rule, not from primitives/) integrate that rule.
"""

from __future__ import annotations

import math

import common_primitives as cp
import numpy as np
import pytest
import reference_models as rm

from primitives import MIN_SPEED, State, VehicleParams, extended_primitive, extended_stop_states, extended_trajectories

POS_TOL = 1e-6  # [m] the bound, whole trajectories
PSI_TOL = 1e-8  # [rad]
RECURSION_TOL = 1e-9  # [m]
RANDOM = cp.random_cases(2026, 300)


def _check(case: cp.Case, n: int = 300, ivp: bool = False) -> tuple[float, float]:
    """States of the default (exact) primitive on a dense grid against the reference; (pos_err, psi_err)."""
    p = extended_primitive(case.state, case.params, case.b, case.s)
    assert (p.t_rule, p.chords) == ("exact", None)
    segs = rm.reference_segments(case.state, case.params, case.b, case.s)
    t = cp.dense_times(p.t_stop, segs, n)
    got = p.states(t)
    ref = (rm.integrate_exact if ivp else rm.quad_exact)(case.state, case.params, case.b, case.s, t)
    assert np.all(np.isfinite(got)), case
    pe, he = cp.pos_err(got, ref), cp.psi_err(got, ref)
    # the heading's own rounding grows with its size (thousands of radians on very long stops)
    scale = max(1.0, float(np.max(np.abs(ref[:, 2]))))
    assert pe < POS_TOL, f"{case}: position error {pe:.3e} m"
    assert he < PSI_TOL + 4e-15 * scale, f"{case}: heading error {he:.3e} rad"
    np.testing.assert_allclose(got[:, 3], ref[:, 3], rtol=0, atol=1e-12 * case.state.v, err_msg=str(case))
    yaw_scale = max(abs(case.state.yaw_rate), float(np.max(np.abs(ref[:, 4]))), 1e-300)
    # a breakpoint's time rounds to ulp(t_stop); the yaw rate moves by up to v rho per second on T stretches
    time_rounding = 4.0 * np.finfo(float).eps * p.t_stop * case.state.v * case.params.curvature_rate_max
    np.testing.assert_allclose(
        got[:, 4], ref[:, 4], rtol=0, atol=1e-9 * yaw_scale + time_rounding + 1e-15, err_msg=str(case)
    )
    return pe, he


# ------------------------------------------------------------------------------------------------------
# Accuracy over the whole admissible input space
# ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("case", cp.TYPE_CASES, ids=str)
def test_type_cases_match_solve_ivp_all_along(case):
    """solve_ivp (DOP853, rtol = atol = 1e-12) of the exact rule: 1e-6 m / 1e-8 rad at 400+ times."""
    _check(case, n=400, ivp=True)


def test_random_cases_match_quadrature_all_along():
    worst = (0.0, 0.0)
    for case in RANDOM:
        pe, he = _check(case, n=150)
        worst = (max(worst[0], pe), max(worst[1], he))
    print(f"exact rule, {len(RANDOM)} random cases: max position error {worst[0]:.2e} m, heading {worst[1]:.2e} rad")


def test_random_cases_match_solve_ivp_at_the_stop():
    for case in RANDOM[:60]:
        got = extended_stop_states(case.state, case.params, [case.b], [case.s])[0]
        ref = rm.integrate_exact(case.state, case.params, case.b, case.s, [np.inf])[0]
        assert math.hypot(got[0] - ref[0], got[1] - ref[1]) < POS_TOL, case
        assert abs(got[2] - ref[2]) < PSI_TOL + 4e-15 * abs(ref[2]), case


def _degenerate_cases() -> list[cp.Case]:
    bmw = VehicleParams.preset("bmw_320i")
    out = []

    def add(name, params, v0, yaw, b, s=1, psi=0.4):
        out.append(cp.Case(name, State(1.0, -1.0, psi, v0, yaw), params, b, s))

    for s in (1, -1):
        for frac in (1.0, -1.0):  # exactly on the friction and on the radius limit, both signs
            add(f"friction-limit{frac:+.0f}{s:+d}", bmw, 15.0, rm.yaw_limit(bmw, -0.8, 15.0, frac, s), -0.8, s)
            add(f"radius-limit{frac:+.0f}{s:+d}", bmw, 2.0, rm.yaw_limit(bmw, -0.5, 2.0, frac, s), -0.5, s)
        add(f"friction-limit+5e-10{s:+d}", bmw, 15.0, rm.yaw_limit(bmw, -0.8, 15.0, 1.0 + 5e-10, s), -0.8, s)
        add(f"radius-limit+5e-10{s:+d}", bmw, 2.0, rm.yaw_limit(bmw, -0.5, 2.0, 1.0 + 5e-10, s), -0.5, s)
    for yaw in (0.0, 1e-14, -1e-14, 1e-9, -1e-9):  # yaw rate (nearly) zero
        add(f"yaw={yaw:g}", bmw, 12.0, yaw, -0.6)
    for v0 in (1e-6, 1e-4, 1e-2):  # near-zero speed
        for frac in (0.0, 0.5, 1.0, -1.0):
            add(f"v0={v0:g} frac={frac}", bmw, v0, rm.yaw_limit(bmw, -0.7, v0, frac), -0.7)
    for b in (-1e-3, -0.01):  # very long stops (thousands of seconds, thousands of radians on the circle)
        for frac in (0.0, 1.0, -1.0):
            add(f"long b={b} frac={frac}", bmw, 40.0, rm.yaw_limit(bmw, b, 40.0, frac), b)
    for b in (-1.0, -0.999999, -0.9999, -0.99):  # b near -1 (friction envelope near 0)
        for frac in (0.0, 1.0, -1.0):
            if b == -1.0 and frac != 0.0:
                continue
            add(f"b={b} frac={frac}", bmw, 25.0, rm.yaw_limit(bmw, b, 25.0, frac), b)
    for steer in (1e-3, 1e-2, 1e3, 1e6, 1e9):  # tiny and huge steering rates
        params = VehicleParams.preset("bmw_320i", steer_rate_max=steer)
        for frac in (0.0, 1.0, -1.0, 0.3):
            add(f"steer={steer:g} frac={frac}", params, 20.0, rm.yaw_limit(params, -0.5, 20.0, frac), -0.5)
            add(f"steer={steer:g} frac={frac} weak", params, 30.0, rm.yaw_limit(params, -0.05, 30.0, frac), -0.05)
    rho = 0.05 / 3.0
    slow = VehicleParams(a_max=9.0, r_turn=6.0, wheelbase=3.0, steer_rate_max=0.05)
    k0 = -rho * 10.0 / (-0.5 * slow.a_max)  # yaw-rate parabola's apex at the start
    add("apex-at-0", slow, 10.0, k0 * 10.0, -0.5)
    return out


DEGENERATE = _degenerate_cases()


@pytest.mark.parametrize("case", DEGENERATE, ids=lambda c: c.name)
def test_degenerate_cases(case):
    _check(case, n=300)
    p = extended_primitive(case.state, case.params, case.b, case.s)
    assert p.stop_state.v == 0.0
    np.testing.assert_allclose(p.states([0.0])[0, :4], case.state.as_array()[:4], rtol=0, atol=1e-12)
    assert p.states([0.0])[0, 4] == pytest.approx(case.state.yaw_rate, rel=1e-9, abs=1e-300)


@pytest.mark.parametrize("case", cp.TYPE_CASES, ids=str)
def test_curvature_is_the_rule_all_along(case):
    """yaw_rate / v along the trajectory is the rule's curvature, evaluated literally (running minimum on a
    fine grid, independent of the stretch structure): so the T-F and T-R contacts are the exact rule's."""
    p = extended_primitive(case.state, case.params, case.b, case.s)
    rule = rm.rule_from(case.state, case.params, case.b, case.s)
    t = np.linspace(0.0, p.t_stop, 200_001)[:-1]
    got = p.states(t)
    kappa = case.s * got[:, 4] / got[:, 3]
    literal = rm.bruteforce_rule_curvature(t, rule.v0, rule.k0, rule.a, rule.c, rule.rho, rule.R)
    # the literal minimum over a grid of step dt lags the true one by at most rho dt
    lag = rule.rho * (t[1] - t[0]) if math.isfinite(rule.rho) else 0.0
    assert np.all(np.abs(kappa - literal) <= 1e-9 * np.abs(literal) + 2.0 * lag + 1e-12), case


def test_exact_and_chord_rules_share_breakpoints_and_types():
    for i, case in enumerate(cp.TYPE_CASES + RANDOM[:100]):
        exact = extended_primitive(case.state, case.params, case.b, case.s)
        chord = extended_primitive(case.state, case.params, case.b, case.s, chords=1, t_rule="chord")
        assert exact.kind == chord.kind and exact.segments == chord.segments, case
        if i < len(cp.TYPE_CASES):
            assert exact.kind == cp.expected_kind(case.name), case


# ------------------------------------------------------------------------------------------------------
# Recursion: truncated and continued with the same action = the same trajectory
# ------------------------------------------------------------------------------------------------------
def _recursion_error(case: cp.Case, fraction: float) -> float:
    """Largest distance [m] between the tail of a primitive after ``fraction`` of its stop time and the
    primitive started from the state there (0 where that state is too slow to start one: MIN_SPEED)."""
    p = extended_primitive(case.state, case.params, case.b, case.s)
    tau = fraction * p.t_stop
    mid = p.truncated(tau).end_state
    if mid.v < MIN_SPEED:
        return 0.0
    q = extended_primitive(mid, case.params, case.b, case.s)
    assert q.t_stop == pytest.approx(p.t_stop - tau, rel=1e-9, abs=1e-12)
    t = np.linspace(0.0, q.t_stop, 150)
    tail, continued = p.states(tau + t), q.states(t)
    return cp.pos_err(tail, continued)


def test_recursion_over_random_truncation_times():
    rng = np.random.default_rng(7)
    worst = 0.0
    for case in cp.TYPE_CASES + RANDOM[:150] + DEGENERATE:
        for fraction in rng.uniform(1e-6, 1.0 - 1e-6, 4):
            error = _recursion_error(case, float(fraction))
            assert error < RECURSION_TOL, (case, fraction, error)
            worst = max(worst, error)
    print(f"exact rule recursion: max tail difference {worst:.2e} m")


@pytest.mark.parametrize("case", [c for c in cp.TYPE_CASES if c.b != -1.0], ids=str)
def test_recursion_at_every_breakpoint(case):
    """Truncated exactly at, and a hair around, every stretch boundary (where the rule switches)."""
    p = extended_primitive(case.state, case.params, case.b, case.s)
    for _, t0, _ in p.segments[1:]:
        for shift in (-1e-9, 0.0, 1e-9):
            fraction = t0 / p.t_stop + shift
            if 0.0 < fraction < 1.0:
                assert _recursion_error(case, fraction) < RECURSION_TOL, (case, fraction)


# ------------------------------------------------------------------------------------------------------
# The vehicle's limits along every trajectory
# ------------------------------------------------------------------------------------------------------
def steering_rates(states: np.ndarray, t: np.ndarray, wheelbase: float) -> np.ndarray:
    """|d delta / dt| [rad/s] by finite differences of the kinematic steering angle delta = atan(L kappa)
    between samples with v > 0 (kappa = yaw_rate / v)."""
    moving = states[:, 3] > 0.0
    delta = np.arctan(wheelbase * states[moving, 4] / states[moving, 3])
    return np.abs(np.diff(delta) / np.diff(t[moving]))


def test_friction_radius_and_steering_rate_limits_hold():
    worst = 0.0
    for case in cp.TYPE_CASES + RANDOM + DEGENERATE:
        if case.state.v < 0.1:  # the steering angle's finite differences drown in rounding of yaw / v there
            continue
        params = case.params
        p = extended_primitive(case.state, params, case.b, case.s)
        t = np.linspace(0.0, p.t_stop, 2001)
        st = p.states(t)
        v, yaw = st[:, 3], np.abs(st[:, 4])
        lateral = yaw * v
        assert np.all(lateral <= params.friction_yaw_limit(case.b) * (1 + 1e-9) + 1e-15 * params.a_max), case
        assert np.all(yaw <= v / params.r_turn * (1 + 1e-9) + 1e-15), case
        rates = steering_rates(st, t, params.wheelbase)
        kappa = np.abs(st[v > 0.0, 4] / v[v > 0.0])
        rounding = 1e-13 * (1.0 + params.wheelbase * kappa[1:]) / np.diff(t[v > 0.0])
        assert np.all(rates <= params.steer_rate_max * (1 + 1e-6) + rounding), case
        worst = max(worst, float(np.max(rates, initial=0.0)) / params.steer_rate_max)
    print(f"exact rule: max steering rate / steer_rate_max = {worst:.6f}")
    assert worst > 0.99  # the T stretches do steer at the limit


def test_trajectories_batch_is_the_exact_rule():
    params = VehicleParams.preset("ford_escort")
    st = State(0.0, 0.0, 0.2, 17.0, 0.1)
    b = np.array([-0.9, -0.6, -0.3, -0.1])
    s = np.array([1, -1, 1, -1])
    got = extended_trajectories(st, params, b, s, n_samples=101)
    for row, bi, si in zip(got, b, s, strict=True):
        p = extended_primitive(st, params, float(bi), int(si))
        t = np.linspace(0.0, p.t_stop, 101)
        ref = rm.quad_exact(st, params, float(bi), int(si), t)
        assert cp.pos_err(row, ref) < POS_TOL
