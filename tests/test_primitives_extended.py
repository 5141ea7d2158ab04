"""The Extended Model's closed forms against the independent numerical reference (tests/reference_models.py).

Mostly the chord rule (t_rule="chord", the paper's linearization); the exact rule, the default, is tested in
tests/test_primitives_exact.py.
"""

from __future__ import annotations

import math

import common_primitives as cp
import numpy as np
import pytest
import reference_models as rm

from primitives import (
    State,
    VehicleParams,
    extended_primitive,
    extended_stop_states,
    extended_trajectories,
    is_admissible,
)

POS_TOL = 1e-6  # m, the bound for the paper's linearization against the chord reference
PSI_TOL = 1e-8  # rad
RANDOM = cp.random_cases(2024, 320)


def _merged(names):
    return [n for i, n in enumerate(names) if i == 0 or names[i - 1] != n]


def _check_against_chords(case: cp.Case, chords: int, n: int = 400, ivp: bool = False):
    """Compare p.states on a dense grid with the chord reference; return (pos_err, psi_err)."""
    p = extended_primitive(case.state, case.params, case.b, case.s, chords=chords, t_rule="chord")
    segs = rm.reference_segments(case.state, case.params, case.b, case.s)
    t = cp.dense_times(p.t_stop, segs, n)
    got = p.states(t)
    integ = rm.integrate_chords if ivp else rm.quad_chords
    ref = integ(case.state, case.params, case.b, case.s, chords, t)
    assert got.shape == (t.size, 5)
    assert np.all(np.isfinite(got)), case
    scale = max(1.0, float(np.max(np.abs(ref[:, 2]))))
    pe, he = cp.pos_err(got, ref), cp.psi_err(got, ref)
    assert pe < POS_TOL, f"{case}: position error {pe:.3e} m"
    assert he < PSI_TOL + 4e-15 * scale, f"{case}: heading error {he:.3e} rad"
    np.testing.assert_allclose(got[:, 3], ref[:, 3], rtol=0, atol=1e-12 * case.state.v, err_msg=str(case))
    yaw_scale = max(abs(case.state.yaw_rate), float(np.max(np.abs(ref[:, 4]))), 1e-300)
    np.testing.assert_allclose(got[:, 4], ref[:, 4], rtol=0, atol=1e-9 * yaw_scale + 1e-15, err_msg=str(case))
    return pe, he


# ------------------------------------------------------------------------------------------------------
# Types A..I and straight braking, both s
# ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("case", cp.TYPE_CASES, ids=str)
def test_every_type_is_produced_and_recognised(case):
    p = extended_primitive(case.state, case.params, case.b, case.s)
    ref = rm.reference_segments(case.state, case.params, case.b, case.s)
    assert rm.kind_of(ref) == cp.expected_kind(case.name)
    assert p.kind == cp.expected_kind(case.name)
    assert p.t_stop == pytest.approx(-case.state.v / (case.b * case.params.a_max), rel=1e-14)
    assert (p.b, p.s, p.chords, p.t_rule) == (case.b, case.s, None, "exact")
    assert p.start == case.state and p.params == case.params
    segs = p.segments
    assert segs[0][1] == 0.0 and segs[-1][2] == pytest.approx(p.t_stop, rel=1e-14)
    for (_, _, t1), (_, t0, _) in zip(segs[:-1], segs[1:], strict=True):
        assert t0 == t1
    assert all(name in ("T", "F", "R") and t1 >= t0 for name, t0, t1 in segs)
    if case.b == -1.0:
        return
    assert _merged([name for name, *_ in segs]) == [name for name, *_ in ref]
    # breakpoints of the exact rule (chords do not move them)
    got_bp = [t0 for (n0, *_), (n1, t0, _) in zip(segs[:-1], segs[1:], strict=True) if n0 != n1]
    ref_bp = [t0 for _, t0, *_ in ref[1:]]
    np.testing.assert_allclose(got_bp, ref_bp, rtol=1e-9, atol=1e-12 * p.t_stop)
    for chords in (1, 3, 64):
        assert extended_primitive(case.state, case.params, case.b, case.s, chords=chords, t_rule="chord").kind == p.kind


@pytest.mark.parametrize("case", cp.TYPE_CASES, ids=str)
def test_paper_linearization_matches_chord_integration_all_along(case):
    """solve_ivp (DOP853, rtol = atol = 1e-12) of the chord yaw rate: 1e-6 m / 1e-8 rad at 400+ times."""
    _check_against_chords(case, 1, n=400, ivp=True)


@pytest.mark.parametrize("case", cp.TYPE_CASES, ids=str)
def test_stop_state_and_state_at(case):
    p = extended_primitive(case.state, case.params, case.b, case.s)
    stop = p.stop_state
    assert isinstance(stop, State) and stop.v == 0.0
    ref = rm.quad_exact(case.state, case.params, case.b, case.s, [p.t_stop])[0]
    assert math.hypot(stop.x - ref[0], stop.y - ref[1]) < POS_TOL
    assert abs(stop.psi - ref[2]) < PSI_TOL
    np.testing.assert_allclose(p.states([p.t_stop, 2 * p.t_stop + 1.0]), [stop.as_array()] * 2, atol=1e-12)
    np.testing.assert_allclose(p.states([-1.0])[0], case.state.as_array(), atol=1e-12)
    tau = 0.37 * p.t_stop
    np.testing.assert_allclose(p.state_at(tau).as_array(), p.states([tau])[0], rtol=0, atol=1e-12)


def test_chords_converge_to_the_exact_rule():
    """chords=k against the unlinearized rule: error(64) < 1e-4 m and falling like 1/k^2."""
    report = []
    for case in [c for c in cp.TYPE_CASES if c.b != -1.0]:
        names = "".join(s[0] for s in rm.reference_segments(case.state, case.params, case.b, case.s))
        t = cp.dense_times(-case.state.v / (case.b * case.params.a_max), n=300)
        exact = rm.quad_exact(case.state, case.params, case.b, case.s, t)
        errs = []
        for k in (1, 4, 16, 64, 256):
            got = extended_primitive(case.state, case.params, case.b, case.s, chords=k, t_rule="chord").states(t)
            errs.append(cp.pos_err(got, exact))
        report.append((case.name, errs))
        if "T" not in names:  # no T stretch: chords change nothing
            assert max(errs) < POS_TOL
            continue
        assert errs[3] < 1e-4, (case, errs)
        assert errs[4] < 1e-5, (case, errs)
        for e0, e1 in zip(errs[1:-1], errs[2:], strict=True):  # k x 4 -> error / 16
            assert e1 < e0 / 8.0 or e1 < 1e-9, (case, errs)
    for name, errs in report:
        print(f"{name:12s} " + " ".join(f"{e:.2e}" for e in errs))


# ------------------------------------------------------------------------------------------------------
# Random cases over the admissible space
# ------------------------------------------------------------------------------------------------------
def test_random_cases_paper_linearization_all_along():
    worst = (0.0, 0.0)
    for case in RANDOM:
        pe, he = _check_against_chords(case, 1, n=150)
        worst = (max(worst[0], pe), max(worst[1], he))
    print(f"random chords=1: max position error {worst[0]:.2e} m, max heading error {worst[1]:.2e} rad")


def test_random_cases_recognised():
    for case in RANDOM:
        ref = rm.reference_segments(case.state, case.params, case.b, case.s)
        p = extended_primitive(case.state, case.params, case.b, case.s)
        if rm.min_stretch(ref) > 1e-6 * p.t_stop:  # unambiguous under rounding
            assert p.kind == rm.kind_of(ref), case


def test_random_cases_many_chords_against_exact():
    worst = 0.0
    for case in RANDOM[:120]:
        p = extended_primitive(case.state, case.params, case.b, case.s, chords=64, t_rule="chord")
        t = cp.dense_times(p.t_stop, n=120)
        got = p.states(t)
        chord_ref = rm.quad_chords(case.state, case.params, case.b, case.s, 64, t)
        assert cp.pos_err(got, chord_ref) < POS_TOL, case
        exact = rm.quad_exact(case.state, case.params, case.b, case.s, t)
        # chord error ~ (chord duration)^2: bound it with the reference's own chords=64 error (+ margin)
        bound = 1.01 * cp.pos_err(chord_ref, exact) + POS_TOL
        assert cp.pos_err(got, exact) <= bound, case
        worst = max(worst, cp.pos_err(got, exact))
    print(f"random chords=64 vs exact rule: max position error {worst:.2e} m")


# ------------------------------------------------------------------------------------------------------
# Degenerate cases
# ------------------------------------------------------------------------------------------------------
def _degenerate_cases():
    bmw = VehicleParams.preset("bmw_320i")
    slow = VehicleParams(a_max=9.0, r_turn=6.0, wheelbase=3.0, steer_rate_max=0.05)
    out = []

    def add(name, params, v0, yaw, b, s=1, psi=0.4):
        out.append(cp.Case(name, State(1.0, -1.0, psi, v0, yaw), params, b, s))

    rho = slow.curvature_rate_max
    # chord slope near zero: tiny deceleration and slow steering from k0 = 0 (yaw rate ~ rho v0 t, flat)
    add("flat-chord", slow, 10.0, 0.0, -0.01)
    add("flat-chord-s-", slow, 10.0, 0.0, -0.01, s=-1)
    # apex exactly / almost exactly at the start: w'(0) = a k0 + rho v0 = 0
    for eps, tag in ((0.0, "apex-at-0"), (1e-9, "apex-just-inside"), (-1e-9, "apex-just-outside")):
        b = -0.5
        k0 = -rho * 10.0 / (b * slow.a_max) * (1 + eps)
        add(tag, slow, 10.0, k0 * 10.0, b)
    # negative chord slope: large k0, slow steering, hard braking
    add("negative-slope", slow, 8.0, rm.yaw_limit(slow, -0.9, 8.0, 0.9), -0.9)
    add("negative-slope-s-", slow, 8.0, rm.yaw_limit(slow, -0.9, 8.0, 0.9, -1), -0.9, s=-1)
    # starts exactly on the limits (friction, radius), both signs
    for frac in (1.0, -1.0):
        for s in (1, -1):
            add(f"friction-limit{frac:+.0f}{s:+d}", bmw, 15.0, rm.yaw_limit(bmw, -0.8, 15.0, frac, s), -0.8, s)
            add(f"radius-limit{frac:+.0f}{s:+d}", bmw, 2.0, rm.yaw_limit(bmw, -0.5, 2.0, frac, s), -0.5, s)
    # within 1e-9 (relative) above the limit: counts as on the limit
    add("friction-limit+5e-10", bmw, 15.0, rm.yaw_limit(bmw, -0.8, 15.0, 1.0 + 5e-10), -0.8)
    add("radius-limit+5e-10", bmw, 2.0, rm.yaw_limit(bmw, -0.5, 2.0, 1.0 + 5e-10), -0.5)
    # straight braking, very small v0, weakest braking
    add("b=-1", bmw, 20.0, 0.0, -1.0)
    for b in (-0.99, -0.5, -0.01):
        for frac in (0.0, 0.5, 1.0, -1.0):
            add(f"v0=1e-3 b={b} frac={frac}", bmw, 1e-3, rm.yaw_limit(bmw, b, 1e-3, frac), b)
    for frac in (0.0, 0.7, 1.0, -1.0):
        add(f"b=-0.01 frac={frac}", bmw, 30.0, rm.yaw_limit(bmw, -0.01, 30.0, frac), -0.01)
        add(f"b=-0.999999 frac={frac}", bmw, 30.0, rm.yaw_limit(bmw, -0.999999, 30.0, frac), -0.999999)
    fast = VehicleParams(a_max=12.0, r_turn=3.0, wheelbase=2.2, steer_rate_max=10.0)
    add("fast-steering", fast, 40.0, rm.yaw_limit(fast, -0.3, 40.0, -1.0), -0.3)
    return out


DEGENERATE = _degenerate_cases()


@pytest.mark.parametrize("case", DEGENERATE, ids=lambda c: c.name)
def test_degenerate_cases(case):
    for chords in (1, 2, 64):
        _check_against_chords(case, chords, n=200)
        p = extended_primitive(case.state, case.params, case.b, case.s, chords=chords, t_rule="chord")
        assert np.all(np.isfinite(np.array([p.stop_state.as_array()])))
        assert p.stop_state.v == 0.0
        # a start within 1e-9 of a limit may be put on the limit
        np.testing.assert_allclose(p.states([0.0])[0, :4], case.state.as_array()[:4], rtol=0, atol=1e-12)
        assert p.states([0.0])[0, 4] == pytest.approx(case.state.yaw_rate, rel=1e-9, abs=1e-300)


def test_straight_braking_is_a_straight_line():
    st = State(2.0, -3.0, 0.7, 20.0, 0.0)
    params = VehicleParams.preset("bmw_320i")
    for s in (1, -1):
        p = extended_primitive(st, params, -1.0, s)
        assert p.kind == "straight"
        t = np.linspace(0, p.t_stop, 50)
        d = st.v * t - 0.5 * params.a_max * t**2
        got = p.states(t)
        np.testing.assert_allclose(got[:, 0], st.x + d * math.cos(st.psi), atol=1e-12 * st.v**2)
        np.testing.assert_allclose(got[:, 1], st.y + d * math.sin(st.psi), atol=1e-12 * st.v**2)
        np.testing.assert_allclose(got[:, 2], st.psi, atol=0)
        np.testing.assert_allclose(got[:, 4], 0.0, atol=0)


# ------------------------------------------------------------------------------------------------------
# Physical limits along every trajectory
# ------------------------------------------------------------------------------------------------------
def _curvature_rate_bound(case, chords, t):
    """Largest curvature rate the chord model can have at each FD interval: rho (1 + |a| dt_i / v(t_i+1))
    on the chord i containing it (at a chord's end the secant slope of the concave yaw-rate parabola
    exceeds its tangent slope by |a| rho dt), rho elsewhere."""
    rule = rm.rule_from(case.state, case.params, case.b, case.s)
    bound = np.full(t.size - 1, rule.rho)
    for name, t0, t1, off in rm.rule_segments(rule):
        if name != "T":
            continue
        nodes = rm.chord_nodes(rule, t0, t1, off, chords)
        for lo, hi in zip(nodes[:-1], nodes[1:], strict=True):
            v_hi = float(rule.v(hi))
            ex = math.inf if v_hi == 0.0 else abs(rule.a) * (hi - lo) / v_hi
            if hi >= rule.t_stop * (1 - 1e-12):
                ex = 0.0  # the last chord to the stop has constant curvature
            m = (t[1:] > lo) & (t[:-1] < hi)
            bound[m] = np.maximum(bound[m], rule.rho * (1 + ex))
    return bound


@pytest.mark.parametrize("chords", [1, 64])
def test_physical_limits_along_every_trajectory(chords):
    worst_rate = 0.0
    for case in cp.TYPE_CASES + DEGENERATE + RANDOM[:150]:
        p = extended_primitive(case.state, case.params, case.b, case.s, chords=chords, t_rule="chord")
        t = np.unique(cp.dense_times(p.t_stop, p.segments, 3000))
        st = p.states(t)
        v, yaw = st[:, 3], st[:, 4]
        c = case.params.friction_yaw_limit(case.b)
        v_err = 4 * np.finfo(float).eps * case.state.v  # rounding of v = v0 + a t near the stop
        assert np.all(np.abs(yaw) * v <= c * (1 + 1e-9) + 1e-15 * case.params.a_max), case
        assert np.all(np.abs(yaw) <= (v + v_err) / case.params.r_turn * (1 + 1e-9)), case
        ok = v > 1e-3 * case.state.v
        kappa = yaw[ok] / v[ok]
        assert np.all(np.abs(kappa) <= 1 / case.params.r_turn * (1 + 1e-9)), case
        tt = t[ok]
        rate = np.diff(kappa) / np.diff(tt)
        bound = _curvature_rate_bound(case, chords, tt)
        slack = 1e-6 * case.params.curvature_rate_max + 1e-9 / np.diff(tt) * np.abs(kappa[1:])
        assert np.all(np.abs(rate) <= bound * (1 + 1e-6) + slack), case
        worst_rate = max(worst_rate, float(np.max(np.abs(rate)) / case.params.curvature_rate_max))
    print(f"chords={chords}: max |d kappa/dt| / (steer_rate_max / L) = {worst_rate:.3f}")


def test_exact_limit_respects_the_curvature_rate():
    """With many chords the rate limit holds except at most |a| dt / v above it (dt = t_stop / 256)."""
    for case in cp.TYPE_CASES + RANDOM[:60]:
        p = extended_primitive(case.state, case.params, case.b, case.s, chords=256, t_rule="chord")
        t = np.linspace(0.0, p.t_stop, 2000)
        st = p.states(t)
        ok = st[:, 3] > 0.5 * case.state.v  # |a| dt / v <= 2 / 256 here
        kappa = st[ok, 4] / st[ok, 3]
        rate = np.abs(np.diff(kappa) / np.diff(t[ok]))
        assert np.all(rate <= case.params.curvature_rate_max * 1.01 + 1e-9), case


# ------------------------------------------------------------------------------------------------------
# Recursion
# ------------------------------------------------------------------------------------------------------
RECURSION_FRACS = (0.11, 0.42, 0.87)


def _continue(case, chords, frac):
    p = extended_primitive(case.state, case.params, case.b, case.s, chords=chords, t_rule="chord")
    tau = frac * p.t_stop
    mid = p.state_at(tau)
    q = extended_primitive(mid, case.params, case.b, case.s, chords=chords, t_rule="chord")
    assert q.t_stop == pytest.approx(p.t_stop - tau, rel=1e-9, abs=1e-12)
    t = np.linspace(0.0, q.t_stop, 120)
    return p.states(tau + t), q.states(t), t, tau


def test_recursion_many_chords_reproduces_the_tail():
    worst = 0.0
    for case in cp.TYPE_CASES:
        for frac in RECURSION_FRACS:
            tail, cont, _, _ = _continue(case, 64, frac)
            worst = max(worst, cp.pos_err(tail, cont))
            assert cp.pos_err(tail, cont) < 1e-4, (case, frac)
    print(f"recursion chords=64, type cases: max tail difference {worst:.2e} m")


def test_recursion_random_cases_bounded():
    """Both continued and uninterrupted tails approximate the same exact (Markov) tail: their difference is
    at most the sum of their chord errors (measured with the reference).  chords=1 is also bounded by the
    measured maximum over this seeded set (with margin)."""
    worst = {1: 0.0, 64: 0.0}
    worst_rel = 0.0
    for case in RANDOM[:100]:
        for chords in (1, 64):
            for frac in RECURSION_FRACS:
                tail, cont, t, tau = _continue(case, chords, frac)
                diff = cp.pos_err(tail, cont)
                exact_tail = rm.quad_exact(case.state, case.params, case.b, case.s, tau + t)
                bound = cp.pos_err(tail, exact_tail) + cp.pos_err(cont, exact_tail) + POS_TOL
                assert diff <= bound, (case, chords, frac, diff, bound)
                worst[chords] = max(worst[chords], diff)
                if chords == 1:
                    path = float(np.sum(np.hypot(np.diff(tail[:, 0]), np.diff(tail[:, 1]))))
                    worst_rel = max(worst_rel, diff / max(path, 1e-12))
    print(
        f"recursion: max tail difference chords=1 {worst[1]:.3e} m ({worst_rel:.2%} of the tail's length), "
        f"chords=64 {worst[64]:.3e} m"
    )
    assert worst[1] < 10.0  # measured 4.8 m on the reference (random-190-like slow steering)
    assert worst_rel < 0.1
    assert worst[64] < 1e-3


# ------------------------------------------------------------------------------------------------------
# Symmetry and rigid motions
# ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("case", [c for c in cp.TYPE_CASES if c.s == 1] + RANDOM[:20], ids=str)
def test_s_minus_one_mirrors_s_plus_one(case):
    st = case.state
    mirrored = State(st.x, st.y, st.psi, st.v, -st.yaw_rate)
    p = extended_primitive(st, case.params, case.b, case.s)
    q = extended_primitive(mirrored, case.params, case.b, -case.s)
    assert q.kind == p.kind
    t = np.linspace(0, p.t_stop, 200)
    expect = rm.mirror(p.states(t), st.psi, (st.x, st.y))
    got = q.states(t)
    assert cp.pos_err(got, expect) < 1e-9 * max(1.0, st.v**2 / case.params.a_max)
    assert cp.psi_err(got, expect) < 1e-10 * max(1.0, float(np.max(np.abs(got[:, 2]))))
    np.testing.assert_allclose(got[:, 4], expect[:, 4], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("case", cp.TYPE_CASES[::3] + RANDOM[:10], ids=str)
def test_rotation_and_translation_move_the_trajectory_rigidly(case):
    st = case.state
    p = extended_primitive(st, case.params, case.b, case.s)
    t = np.linspace(0, p.t_stop, 100)
    base = p.states(t)
    for dpsi, dx, dy in ((0.9, 0.0, 0.0), (-2.5, 120.0, -7.0), (0.0, -1e3, 3e3)):
        moved = State(st.x + dx, st.y + dy, st.psi + dpsi, st.v, st.yaw_rate)
        got = extended_primitive(moved, case.params, case.b, case.s).states(t)
        expect = rm.rigid(base, dpsi, dx, dy, (st.x, st.y))
        assert cp.pos_err(got, expect) < 1e-9 * max(1.0, abs(dx) + abs(dy), st.v**2 / case.params.a_max)
        assert cp.psi_err(got, expect) < 1e-11 * max(1.0, float(np.max(np.abs(got[:, 2]))))
        np.testing.assert_allclose(got[:, 3:], base[:, 3:], rtol=1e-13, atol=1e-15)


# ------------------------------------------------------------------------------------------------------
# Vectorized batch evaluation
# ------------------------------------------------------------------------------------------------------
BATCH_STATES = [State(0.0, 0.0, 0.3, 16.0, 0.0), State(-4.0, 2.0, -1.2, 9.0, 0.15), State(1.0, 1.0, 2.0, 3.0, -0.3)]


@pytest.mark.parametrize("st", BATCH_STATES, ids=lambda s: f"v{s.v}-yaw{s.yaw_rate}")
@pytest.mark.parametrize("chords", [1, 7])
def test_stop_states_batch_equals_per_primitive(st, chords):
    params = VehicleParams.preset("bmw_320i")
    b = np.linspace(-0.999, -0.05, 41)
    s = np.where(np.arange(b.size) % 2 == 0, 1, -1)
    keep = is_admissible(st, params, b, s)
    assert keep.shape == b.shape and keep.dtype == bool
    ref = [rm.reference_admissible(st, params, bi, si) for bi, si in zip(b, s, strict=True)]
    np.testing.assert_array_equal(keep, ref)
    b, s = b[keep], s[keep]
    got = extended_stop_states(st, params, b, s, chords=chords, t_rule="chord")
    assert got.shape == (b.size, 5)
    for row, bi, si in zip(got, b, s, strict=True):
        one = extended_primitive(st, params, float(bi), int(si), chords=chords, t_rule="chord").stop_state.as_array()
        np.testing.assert_allclose(row, one, rtol=1e-12, atol=1e-10)


def test_stop_states_broadcasting():
    params = VehicleParams.preset("bmw_320i")
    st = State(0.0, 0.0, 0.3, 16.0, 0.0)  # admissible for every (b, s)
    b = np.linspace(-1.0, -0.05, 9)
    rows = extended_stop_states(st, params, b, 1)
    assert rows.shape == (9, 5)
    np.testing.assert_allclose(extended_stop_states(st, params, b, np.ones(9)), rows, rtol=0, atol=0)
    two = extended_stop_states(st, params, -0.5, [1, -1])
    assert two.shape == (2, 5)
    np.testing.assert_allclose(two[1], rm.mirror(two[:1], st.psi, (st.x, st.y))[0], atol=1e-10)
    grid = extended_stop_states(st, params, b[:, None], np.array([1, -1])[None, :])
    assert grid.shape[-1] == 5 and grid.reshape(-1, 5).shape[0] == 18
    assert np.all(is_admissible(st, params, b[:, None], np.array([1, -1])[None, :]))
    assert is_admissible(st, params, b[:, None], np.array([1, -1])[None, :]).size == 18


@pytest.mark.parametrize("n_samples", [2, 250])
def test_trajectories_batch_equals_states(n_samples):
    params = VehicleParams.preset("bmw_320i")
    st = State(5.0, -1.0, 0.8, 14.0, 0.0)
    b = np.linspace(-1.0, -0.1, 30)
    s = np.where(np.arange(b.size) % 3 == 0, -1, 1)
    got = extended_trajectories(st, params, b, s, n_samples=n_samples)
    assert got.shape == (b.size, n_samples, 5)
    for traj, bi, si in zip(got, b, s, strict=True):
        p = extended_primitive(st, params, float(bi), int(si))
        expect = p.states(np.linspace(0.0, p.t_stop, n_samples))
        np.testing.assert_allclose(traj, expect, rtol=1e-12, atol=1e-10)
        assert 0.0 <= traj[-1, 3] <= 4 * np.finfo(float).eps * st.v


def test_batch_random_stop_states_match_reference():
    for case in RANDOM[:80]:
        got = extended_stop_states(case.state, case.params, [case.b], [case.s])[0]
        ref = rm.quad_exact(case.state, case.params, case.b, case.s, [np.inf])[0]
        assert math.hypot(got[0] - ref[0], got[1] - ref[1]) < POS_TOL, case
        assert abs(got[2] - ref[2]) < PSI_TOL + 4e-15 * abs(ref[2]), case


# ------------------------------------------------------------------------------------------------------
# Golden file
# ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("entry", cp.load_golden(), ids=lambda e: f"{e['type']}{e['s']:+d}")
def test_golden_stop_states(entry):
    case = cp.golden_case(entry)
    p = extended_primitive(case.state, case.params, case.b, case.s)
    assert p.kind == entry["type"]
    assert p.t_stop == pytest.approx(entry["t_stop"], rel=1e-14)
    paper = extended_primitive(case.state, case.params, case.b, case.s, chords=1, t_rule="chord")
    np.testing.assert_allclose(paper.stop_state.as_array()[:3], entry["stop_paper"], atol=1e-4)
    np.testing.assert_allclose(p.stop_state.as_array()[:3], entry["stop_exact"], atol=1e-4)
    many = extended_primitive(case.state, case.params, case.b, case.s, chords=512, t_rule="chord").stop_state
    np.testing.assert_allclose(many.as_array()[:3], entry["stop_exact"], atol=1e-4)


def test_extended_states_and_kinds_batch():
    from primitives import extended_kinds, extended_states

    params = VehicleParams.preset("bmw_320i")
    st = State(0.0, 1.0, -0.4, 18.0, 0.0)
    b = np.linspace(-1.0, -0.2, 12)
    s = np.where(np.arange(b.size) % 2 == 0, 1, -1)
    t = np.linspace(0.0, 3.0, 33)
    got = extended_states(st, params, b, s, t, chords=2, t_rule="chord")
    kinds = extended_kinds(st, params, b, s)
    assert got.shape == (12, 33, 5) and kinds.shape == (12,)
    for row, kind, bi, si in zip(got, kinds, b, s, strict=True):
        p = extended_primitive(st, params, float(bi), int(si), chords=2, t_rule="chord")
        np.testing.assert_allclose(row, p.states(t), rtol=1e-12, atol=1e-10)
        assert kind == p.kind == rm.reference_kind(st, params, float(bi), int(si))


def test_restart_inside_friction_stretch_starts_on_f():
    """D, E, H start on F: exactly what a primitive truncated inside an F stretch hands to the next one."""
    seen = set()
    for case in [c for c in cp.TYPE_CASES + RANDOM[:100] if c.b != -1.0]:  # straight: one "F" (E = 0)
        p = extended_primitive(case.state, case.params, case.b, case.s)
        for name, t0, t1 in p.segments:
            if name != "F" or t1 - t0 < 1e-6 * p.t_stop:
                continue
            mid = p.state_at(0.5 * (t0 + t1))
            assert is_admissible(mid, case.params, case.b, case.s).all(), case
            q = extended_primitive(mid, case.params, case.b, case.s)
            assert q.kind in ("D", "E", "H"), (case, q.kind)
            assert q.kind == rm.reference_kind(mid, case.params, case.b, case.s)
            assert q.segments[0][0] == "F"
            seen.add(q.kind)
    assert seen == {"D", "E", "H"}
