"""Self-tests of the numerical reference (tests/reference_models.py) before the primitives rely on it."""

from __future__ import annotations

import math

import common_primitives as cp
import numpy as np
import pytest
import reference_models as rm

from primitives import State, VehicleParams

GOLDEN = cp.load_golden()


@pytest.mark.parametrize("entry", GOLDEN, ids=[f"{e['type']}{e['s']:+d}" for e in GOLDEN])
def test_reference_reproduces_golden_stop_states(entry):
    case = cp.golden_case(entry)
    paper = rm.integrate_chords(case.state, case.params, case.b, case.s, 1, [np.inf])[0]
    exact = rm.integrate_exact(case.state, case.params, case.b, case.s, [np.inf])[0]
    assert np.max(np.abs(paper[:3] - entry["stop_paper"])) < 1e-4
    assert np.max(np.abs(exact[:3] - entry["stop_exact"])) < 1e-4
    assert rm.rule_from(case.state, case.params, case.b, case.s).t_stop == pytest.approx(entry["t_stop"], rel=1e-14)
    assert rm.reference_kind(case.state, case.params, case.b, case.s) == entry["type"]
    assert paper[3] == 0.0


@pytest.mark.parametrize("case", cp.TYPE_CASES, ids=str)
def test_type_cases_have_their_type(case):
    segs = rm.reference_segments(case.state, case.params, case.b, case.s)
    assert rm.kind_of(segs) == cp.expected_kind(case.name)
    assert rm.min_stretch(segs) > 1e-3  # unambiguous


def _random_rules(seed, n):
    return [rm.rule_from(c.state, c.params, c.b, c.s) for c in cp.random_cases(seed, n) if c.b != -1.0]


def test_structure_equals_bruteforce_running_minimum():
    """Structured k(t) equals the literal formula min(k0 + rho t, min_tau E + rho (t - tau))."""
    rules = _random_rules(11, 150) + [rm.rule_from(c.state, c.params, c.b, c.s) for c in cp.TYPE_CASES if c.b != -1.0]
    for r in rules:
        t = np.linspace(0.0, r.t_stop * (1 - 1e-9), 200_001)
        brute = rm.bruteforce_rule_curvature(t, r.v0, r.k0, r.a, r.c, r.rho, r.R)
        exact = rm.exact_rule_curvature(t, r.v0, r.k0, r.a, r.c, r.rho, r.R)
        # the grid minimum misses the true minimum by at most (slope of h) * dt
        slope = r.rho + 2 * abs(r.a) * r.c / max(math.sqrt(r.c * r.R), 1e-300) ** 3
        assert np.max(np.abs(brute - exact)) <= slope * (t[1] - t[0]) + 1e-12 * (1 / r.R), r
        assert np.all(exact <= r.envelope(t) * (1 + 1e-12) + 1e-15)
        assert np.all(np.diff(exact) <= r.rho * np.diff(t) * (1 + 1e-9) + 1e-15)


@pytest.mark.parametrize("case", [c for c in cp.TYPE_CASES if c.b != -1.0], ids=str)
def test_breakpoints_found_independently_on_a_dense_grid(case):
    r = rm.rule_from(case.state, case.params, case.b, case.s)
    segs = rm.rule_segments(r)
    t = np.linspace(0.0, r.t_stop * (1 - 1e-12), 400_001)
    found = rm.dense_breakpoints(t, r.v0, r.k0, r.a, r.c, r.rho, r.R)
    inner = [(s0[0] + s1[0], s1[1]) for s0, s1 in zip(segs[:-1], segs[1:], strict=True)]
    assert [name for name, _ in found] == [name for name, _ in inner]
    for (_, tf), (_, ts) in zip(found, inner, strict=True):
        assert tf == pytest.approx(ts, rel=1e-9, abs=1e-12)


def test_quadrature_equals_ivp_integration():
    cases = cp.TYPE_CASES + [c for c in cp.random_cases(5, 60) if -c.state.v / (c.b * c.params.a_max) < 20.0]
    worst = 0.0
    for c in cases:
        segs = rm.reference_segments(c.state, c.params, c.b, c.s)
        t = cp.dense_times(segs[-1][2], segs, 60)
        for chords in (None, 1, 3):
            if chords is None:
                a = rm.integrate_exact(c.state, c.params, c.b, c.s, t)
                b = rm.quad_exact(c.state, c.params, c.b, c.s, t)
            else:
                a = rm.integrate_chords(c.state, c.params, c.b, c.s, chords, t)
                b = rm.quad_chords(c.state, c.params, c.b, c.s, chords, t)
            worst = max(worst, cp.pos_err(a, b))
            assert cp.pos_err(a, b) < 1e-8, c
            assert cp.psi_err(a, b) < 1e-10, c
            np.testing.assert_array_equal(a[:, 3:], b[:, 3:])
    print(f"quadrature vs solve_ivp: max position difference {worst:.2e} m")


def test_quadrature_long_primitive_against_ivp():
    """b = -0.01 at 25 m/s: tens of revolutions."""
    p = VehicleParams(a_max=9.0, r_turn=5.0, wheelbase=2.5, steer_rate_max=0.4)
    st = State(0.0, 0.0, 0.2, 25.0, 0.05)
    t = np.linspace(0.0, 1e9, 7)
    a = rm.integrate_exact(st, p, -0.01, 1, t)
    b = rm.quad_exact(st, p, -0.01, 1, t)
    assert a[-1, 2] - st.psi > 150.0
    assert cp.pos_err(a, b) < 1e-7
    assert cp.psi_err(a, b) < 1e-9


def test_literal_basic_model_equals_numerical_basic():
    rng = np.random.default_rng(3)
    for _ in range(40):
        p = VehicleParams(a_max=rng.uniform(3, 12), r_turn=rng.uniform(3, 20), wheelbase=2.5, steer_rate_max=1.0)
        st = State(rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-3, 3), rng.uniform(0.5, 40), 0.0)
        b = float(rng.uniform(-0.999, -0.01))
        t_stop = -st.v / (b * p.a_max)
        t = np.linspace(0, t_stop, 50)
        lit = rm.basic_paper(st, p, b, t)
        num = rm.integrate_basic(st, p, b, 1, t, method="quad")
        assert cp.pos_err(lit, num) < 1e-9 * max(1.0, st.v**2 / p.a_max)
        assert np.max(np.abs(lit[:, 2] - num[:, 2])) < 1e-9
        np.testing.assert_allclose(lit[:, 3:], num[:, 3:], rtol=1e-12, atol=1e-12)


def test_exact_rule_tends_to_basic_model_for_fast_steering():
    p = VehicleParams(a_max=10.0, r_turn=8.0, wheelbase=2.5, steer_rate_max=1e7)
    for b in (-0.3, -0.7, -0.95):
        st = State(0.0, 0.0, 0.4, 15.0, 0.0)
        t = np.linspace(0, -st.v / (b * p.a_max), 30)
        ext = rm.quad_exact(st, p, b, 1, t)
        bas = rm.integrate_basic(st, p, b, 1, t, method="quad")
        assert cp.pos_err(ext, bas) < 1e-4


def test_chords_converge_quadratically_to_exact():
    for c in [
        c for c in cp.TYPE_CASES if "T" in "".join(s[0] for s in rm.reference_segments(c.state, c.params, c.b, c.s))
    ]:
        segs = rm.reference_segments(c.state, c.params, c.b, c.s)
        t = cp.dense_times(segs[-1][2], segs, 100)
        exact = rm.quad_exact(c.state, c.params, c.b, c.s, t)
        errs = [cp.pos_err(rm.quad_chords(c.state, c.params, c.b, c.s, k, t), exact) for k in (4, 8, 16, 32, 64)]
        assert errs[-1] < 1e-4
        ratios = [e0 / e1 for e0, e1 in zip(errs[:-1], errs[1:], strict=True)]
        assert all(3.0 < q < 5.0 for q in ratios), (c, errs)


def test_reference_is_markov_in_v_and_k():
    """Exact rule: restarting from the state at tau with the same (b, s) reproduces the tail."""
    for c in cp.TYPE_CASES + cp.random_cases(17, 40):
        segs = rm.reference_segments(c.state, c.params, c.b, c.s)
        t_stop = segs[-1][2]
        for frac in (0.13, 0.5, 0.91):
            tau = frac * t_stop
            mid = rm.quad_exact(c.state, c.params, c.b, c.s, [tau])[0]
            st2 = State(*mid)
            t = np.linspace(0.0, t_stop - tau, 40)
            tail = rm.quad_exact(c.state, c.params, c.b, c.s, tau + t)
            cont = rm.quad_exact(st2, c.params, c.b, c.s, t)
            assert cp.pos_err(tail, cont) < 1e-7 * max(1.0, c.state.v**2 / c.params.a_max), c
            assert cp.psi_err(tail, cont) < 1e-8 * max(1.0, abs(tail[-1, 2])), c


def test_mirror_and_rigid_helpers():
    st = np.array([[1.0, 2.0, 0.5, 3.0, 0.1]])
    np.testing.assert_allclose(rm.mirror(rm.mirror(st, 0.3, (1, 1)), 0.3, (1, 1)), st)
    moved = rm.rigid(st, math.pi / 2, 1.0, 0.0)
    np.testing.assert_allclose(moved[0, :3], [-2.0 + 1.0, 1.0, 0.5 + math.pi / 2])
