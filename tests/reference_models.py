"""Independent numerical reference for the braking primitives (Basic and Extended Model).

Written from MODEL-NOTES.md ("The Extended Model as one rule") and the paper, without looking at
``primitives/``' closed forms.  Everything here is numerical except the trivial heading antiderivatives
of the yaw-rate pieces (polynomials, a logarithm); positions are always integrated numerically.

The rule, in the s-frame (curvatures and yaw rates multiplied by s):

    E(t) = min(c / v(t)^2, 1/R),  c = a_max sqrt(1 - b^2),  v(t) = v0 + a t,  a = b a_max
    k(t) = min(k0 + rho t,  min_{tau in [0, t]} (E(tau) + rho (t - tau)))
         = rho t + min(k0, min_{tau <= t} h(tau)),   h(tau) = E(tau) - rho tau

h is convex and decreasing up to t_FT (slope of c/v^2 equals rho), increasing up to t_R (c/v^2 = 1/R),
and decreasing (slope -rho) on the radius limit.  The running minimum of h therefore has a simple
structure, which :func:`rule_segments` uses; :func:`bruteforce_rule_curvature` evaluates the defining
formula literally on a grid and serves as the check of that structure.

Two integrators of the same pieces:
* ``integrate_*``: scipy.integrate.solve_ivp (DOP853, rtol = atol = 1e-12) of x, y, psi, piecewise between
  breakpoints (and chord nodes), so no kink is crossed inside a step;
* ``quad_*``: vectorized composite Gauss-Legendre quadrature of v cos(psi), v sin(psi) with the analytic
  heading of each piece; fast enough for hundreds of random cases with thousands of revolutions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

KINDS = {"TFR": "A", "TFTR": "B", "TR": "C", "FTR": "D", "FR": "E", "R": "F", "TFT": "G", "FT": "H", "T": "I"}
ADMISSIBLE_RTOL = 1e-9


# ----------------------------------------------------------------------------------------------------------
# The rule and its breakpoints
# ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Rule:
    """Scalars of one primitive in the s-frame."""

    v0: float
    k0: float
    a: float  # b * a_max (< 0)
    c: float  # a_max * sqrt(1 - b^2)
    rho: float  # steer_rate_max / wheelbase
    R: float  # r_turn

    @property
    def t_stop(self) -> float:
        return -self.v0 / self.a

    def v(self, t):
        t = np.asarray(t, dtype=float)
        return np.where(t >= self.t_stop, 0.0, np.maximum(self.v0 + self.a * t, 0.0))

    def envelope(self, t):
        v = self.v(t)
        with np.errstate(divide="ignore"):
            return np.minimum(self.c / (v * v), 1.0 / self.R)


def rule_from(state, params, b: float, s: int) -> Rule:
    a = b * params.a_max
    c = params.a_max * math.sqrt(max(0.0, 1.0 - b * b))
    return Rule(
        v0=state.v,
        k0=s * state.yaw_rate / state.v,
        a=a,
        c=c,
        rho=params.steer_rate_max / params.wheelbase,
        R=params.r_turn,
    )


def rule_segments(rule: Rule, tol: float = ADMISSIBLE_RTOL):
    """Stretches of the rule: tuple of (name, t0, t1, offset); name in T, F, R (S = straight, b = -1).

    On T the s-frame curvature is ``offset + rho t``; on F it is c / v^2; on R it is 1/R.
    ``tol`` is the relative tolerance for "starts on the friction / radius limit".
    """
    v0, k0, a, c, rho, R = rule.v0, rule.k0, rule.a, rule.c, rule.rho, rule.R
    t_stop = rule.t_stop
    kR = 1.0 / R
    if c == 0.0:
        return (("S", 0.0, t_stop, 0.0),)
    v_R = math.sqrt(c * R)
    t_R = max((v_R - v0) / a, 0.0)  # friction curve reaches 1/R
    v_FT = (-2.0 * a * c / rho) ** (1.0 / 3.0)
    t_FT = (v_FT - v0) / a  # slope of c/v^2 equals rho (may be < 0)
    E0 = min(c / v0**2, kR)

    def h(t):
        return c / (v0 + a * t) ** 2 - rho * t

    segs = []

    def t_stretch(t_start, offset):
        t_TR = (kR - offset) / rho
        if t_TR >= t_stop:
            segs.append(("T", t_start, t_stop, offset))
        else:
            segs.append(("T", t_start, t_TR, offset))
            segs.append(("R", t_TR, t_stop, 0.0))

    if k0 >= kR * (1.0 - tol):  # on the radius limit (admissibility implies t_R == 0)
        segs.append(("R", 0.0, t_stop, 0.0))
        return tuple(segs)
    if t_R == 0.0:  # envelope is 1/R already, k0 below it
        t_stretch(0.0, k0)
        return tuple(segs)
    t_star = min(max(t_FT, 0.0), t_R)
    if k0 >= E0 * (1.0 - tol):  # starts on the friction limit
        if t_star > 0.0:
            segs.append(("F", 0.0, t_star, 0.0))
            if t_star >= t_R:
                segs.append(("R", t_R, t_stop, 0.0))
            else:
                t_stretch(t_star, h(t_star))
        else:
            t_stretch(0.0, E0)  # friction curve already steeper than rho: leave on the tangent at once
        return tuple(segs)
    # k0 strictly below the friction curve: does the line k0 + rho t meet it before t_star?
    if t_star > 0.0 and h(t_star) < k0:
        t_TF = brentq(lambda t: h(t) - k0, 0.0, t_star, xtol=1e-15, rtol=1e-15, maxiter=200)
        segs.append(("T", 0.0, t_TF, k0))
        segs.append(("F", t_TF, t_star, 0.0))
        if t_star >= t_R:
            segs.append(("R", t_R, t_stop, 0.0))
        else:
            t_stretch(t_star, h(t_star))
    else:
        t_stretch(0.0, k0)
    return tuple(segs)


def kind_of(segments) -> str:
    """Type A..I (or "straight") from the sequence of stretch names."""
    names = "".join(name for name, *_ in segments)
    if names == "S":
        return "straight"
    merged = "".join(ch for i, ch in enumerate(names) if i == 0 or names[i - 1] != ch)
    return KINDS[merged]


def min_stretch(segments) -> float:
    """Shortest stretch duration (small values make the type ambiguous under rounding)."""
    return min(t1 - t0 for _, t0, t1, *_ in segments)


def exact_rule_curvature(t, v0, k0, a, c, rho, R):
    """s-frame curvature k(t) of the exact rule (from the structure of the running minimum)."""
    rule = Rule(v0, k0, a, c, rho, R)
    t = np.clip(np.asarray(t, dtype=float), 0.0, rule.t_stop)
    out = np.empty_like(t)
    for name, t0, t1, off in rule_segments(rule):
        m = (t >= t0) & (t <= t1)
        if name == "T":
            out[m] = off + rho * t[m]
        elif name == "F":
            out[m] = c / rule.v(t[m]) ** 2
        elif name == "R":
            out[m] = 1.0 / R
        else:
            out[m] = 0.0
    return out


def bruteforce_rule_curvature(t_grid, v0, k0, a, c, rho, R):
    """The defining formula evaluated literally on an increasing grid starting at 0 (running minimum)."""
    rule = Rule(v0, k0, a, c, rho, R)
    t_grid = np.asarray(t_grid, dtype=float)
    h = rule.envelope(t_grid) - rho * t_grid
    return np.minimum(k0 + rho * t_grid, np.minimum.accumulate(h) + rho * t_grid)


def dense_breakpoints(t_grid, v0, k0, a, c, rho, R):
    """Breakpoints found independently of :func:`rule_segments`: sign changes of the 'active limit' on a dense
    grid of the brute-force rule, polished by brentq on the difference of the two limits involved."""
    rule = Rule(v0, k0, a, c, rho, R)
    t_grid = np.asarray(t_grid, dtype=float)
    k = bruteforce_rule_curvature(t_grid, v0, k0, a, c, rho, R)
    E = rule.envelope(t_grid)
    on_env = np.abs(k - E) <= 1e-12 * np.maximum(1.0, np.abs(E))
    on_R = on_env & (E >= 1.0 / R * (1 - 1e-14))
    label = np.where(on_R, 2, np.where(on_env, 1, 0))  # 0 T, 1 F, 2 R
    changes = np.nonzero(np.diff(label))[0]
    out = []
    for i in changes:
        lo, hi = t_grid[i], t_grid[i + 1]
        pair = (label[i], label[i + 1])
        if pair == (0, 1):  # T -> F: line k0 + rho t meets c/v^2

            def f(t):
                return k0 + rho * t - c / rule.v(t) ** 2
        elif pair in ((0, 2), (1, 2)):  # T -> R or F -> R
            if pair == (1, 2):

                def f(t):
                    return c / rule.v(t) ** 2 - 1.0 / R
            else:
                off = k[i] - rho * t_grid[i]

                def f(t, off=off):
                    return off + rho * t - 1.0 / R
        elif pair == (1, 0):  # F -> T: slope of c/v^2 reaches rho

            def f(t):
                return -2.0 * a * c / rule.v(t) ** 3 - rho
        else:
            out.append(("?", lo))
            continue
        # tangential transitions (F -> T) are detected late on the grid, near-touching ones early: widen
        width = hi - lo
        while f(lo) * f(hi) > 0 and (lo > 0.0 or hi < t_grid[-1]):
            width *= 2.0
            lo, hi = max(0.0, lo - width), min(t_grid[-1], hi + width)
        t_b = brentq(f, lo, hi, xtol=1e-15) if f(lo) * f(hi) < 0 else lo
        out.append(("TFR"[pair[0]] + "TFR"[pair[1]], t_b))
    return out


# ----------------------------------------------------------------------------------------------------------
# Yaw-rate pieces (smooth inside) and their analytic headings
# ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Piece:
    """Yaw-rate piece on [t0, t1] in the s-frame: kind 'T' (v (k1 + rho u)), 'L' (w1 + m u), 'F' (c / v),
    'R' (v / R), 'S' (0), with u = t - t0."""

    kind: str
    t0: float
    t1: float
    p1: float = 0.0  # T: k at t0; L: w at t0
    p2: float = 0.0  # L: slope


def _w(rule: Rule, piece: Piece, t):
    u = np.asarray(t, dtype=float) - piece.t0
    v = rule.v(t)
    if piece.kind == "T":
        return v * (piece.p1 + rule.rho * u)
    if piece.kind == "L":
        return piece.p1 + piece.p2 * u
    if piece.kind == "F":
        return rule.c / v
    if piece.kind == "R":
        return v / rule.R
    return np.zeros_like(u)


def _dpsi(rule: Rule, piece: Piece, t):
    """s-frame heading change from piece.t0 to t."""
    u = np.asarray(t, dtype=float) - piece.t0
    v1 = rule.v0 + rule.a * piece.t0
    if piece.kind == "T":
        k1, rho, a = piece.p1, rule.rho, rule.a
        return v1 * k1 * u + (v1 * rho + a * k1) * u * u / 2.0 + a * rho * u**3 / 3.0
    if piece.kind == "L":
        return piece.p1 * u + piece.p2 * u * u / 2.0
    if piece.kind == "F":
        return rule.c / rule.a * np.log1p(rule.a * u / v1)
    if piece.kind == "R":
        return (v1 * u + rule.a * u * u / 2.0) / rule.R
    return np.zeros_like(u)


def exact_pieces(rule: Rule):
    pieces = []
    for name, t0, t1, off in rule_segments(rule):
        if t1 <= t0:
            continue
        pieces.append(Piece(name, t0, t1, off + rule.rho * t0 if name == "T" else 0.0))
    return pieces


def chord_nodes(rule: Rule, t0: float, t1: float, offset: float, chords: int):
    """Chord nodes of one T stretch: apex split (strictly inside), then ``chords`` equal chords per part."""
    a, rho, v0 = rule.a, rule.rho, rule.v0
    t_ax = -(a * offset + rho * v0) / (2.0 * a * rho)  # w'(t) = a k + rho v = 0
    parts = [t0, t_ax, t1] if t0 < t_ax < t1 else [t0, t1]
    nodes = [t0]
    for lo, hi in zip(parts[:-1], parts[1:], strict=True):
        nodes.extend(lo + (hi - lo) * np.arange(1, chords + 1) / chords)
    nodes[-1] = t1
    return np.array(nodes)


def chord_pieces(rule: Rule, chords: int):
    pieces = []
    for name, t0, t1, off in rule_segments(rule):
        if t1 <= t0:
            continue
        if name != "T":
            pieces.append(Piece(name, t0, t1))
            continue
        nodes = chord_nodes(rule, t0, t1, off, chords)
        w = rule.v(nodes) * (off + rule.rho * nodes)
        for i in range(len(nodes) - 1):
            if nodes[i + 1] > nodes[i]:
                slope = (w[i + 1] - w[i]) / (nodes[i + 1] - nodes[i])
                pieces.append(Piece("L", nodes[i], nodes[i + 1], w[i], slope))
    return pieces


def basic_rule(state, params, b: float) -> Rule:
    """The Basic Model as the rule with rho = inf and k0 = E(0): yaw rate = v E(t)."""
    a = b * params.a_max
    c = params.a_max * math.sqrt(max(0.0, 1.0 - b * b))
    return Rule(v0=state.v, k0=0.0, a=a, c=c, rho=math.inf, R=params.r_turn)


def basic_pieces(rule: Rule):
    if rule.c == 0.0:
        return [Piece("S", 0.0, rule.t_stop)]
    t_fr = max((math.sqrt(rule.c * rule.R) - rule.v0) / rule.a, 0.0)
    pieces = [Piece("F", 0.0, t_fr)] if t_fr > 0 else []
    return pieces + [Piece("R", t_fr, rule.t_stop)]


# ----------------------------------------------------------------------------------------------------------
# Integrators
# ----------------------------------------------------------------------------------------------------------
def _check_t(t_eval, t_stop):
    t = np.clip(np.atleast_1d(np.asarray(t_eval, dtype=float)), 0.0, t_stop)
    return t


def _ivp(state, rule: Rule, s: int, pieces, t_eval, rtol=1e-12, atol=1e-12):
    t_eval = _check_t(t_eval, rule.t_stop)
    out = np.empty((t_eval.size, 5))
    y = np.array([state.x, state.y, state.psi])
    assigned = np.zeros(t_eval.size, bool)
    for piece in pieces:

        def rhs(t, z, piece=piece):
            v = rule.v0 + rule.a * t
            return [v * math.cos(z[2]), v * math.sin(z[2]), s * float(_w(rule, piece, t))]

        sel = np.nonzero((t_eval >= piece.t0) & (t_eval <= piece.t1) & ~assigned)[0]
        ts = np.unique(np.concatenate([t_eval[sel], [piece.t1]]))
        sol = solve_ivp(rhs, (piece.t0, piece.t1), y, method="DOP853", rtol=rtol, atol=atol, t_eval=ts)
        if not sol.success:
            raise RuntimeError(sol.message)
        out[sel, :3] = sol.y.T[np.searchsorted(ts, t_eval[sel])]
        assigned[sel] = True
        y = sol.y[:, -1]
    out[~assigned, :3] = y
    out[:, 3] = rule.v(t_eval)
    out[:, 4] = yaw_rate_at(rule, s, pieces, t_eval)
    return out


_GL_N = 12
_GL_X, _GL_W = np.polynomial.legendre.leggauss(_GL_N)


def _subdivide(rule: Rule, piece: Piece, max_dpsi: float = 0.25):
    """Boundaries of sub-intervals of a piece: heading change <= max_dpsi, and for F (1/v near the stop)
    geometric grading towards t_stop."""
    probe = np.linspace(piece.t0, piece.t1, 65)
    wmax = float(np.max(np.abs(_w(rule, piece, probe))))
    n = max(1, math.ceil(wmax * (piece.t1 - piece.t0) * 1.05 / max_dpsi))
    edges = np.linspace(piece.t0, piece.t1, n + 1)
    if piece.kind == "F":
        d0, d1 = rule.t_stop - piece.t0, rule.t_stop - piece.t1
        m = max(1, math.ceil(math.log(d0 / d1) / math.log(1.5)))
        geo = rule.t_stop - d0 * (d1 / d0) ** (np.arange(m + 1) / m)
        edges = np.union1d(edges, geo)
        edges[0], edges[-1] = piece.t0, piece.t1
    return edges


def _gl_xy(rule: Rule, s: int, piece: Piece, psi1: float, lo, hi):
    """Integral of v (cos psi, sin psi) over [lo_i, hi_i] (arrays) inside one piece."""
    lo = np.asarray(lo, dtype=float)[:, None]
    hi = np.asarray(hi, dtype=float)[:, None]
    half = (hi - lo) / 2.0
    tau = lo + half * (_GL_X[None, :] + 1.0)
    psi = psi1 + s * _dpsi(rule, piece, tau)
    v = rule.v(tau)
    wx = (half * _GL_W[None, :] * v * np.cos(psi)).sum(axis=1)
    wy = (half * _GL_W[None, :] * v * np.sin(psi)).sum(axis=1)
    return wx, wy


def _quad(state, rule: Rule, s: int, pieces, t_eval):
    t_eval = _check_t(t_eval, rule.t_stop)
    out = np.empty((t_eval.size, 5))
    x, y, psi = state.x, state.y, state.psi
    assigned = np.zeros(t_eval.size, bool)
    for piece in pieces:
        edges = _subdivide(rule, piece)
        dx, dy = _gl_xy(rule, s, piece, psi, edges[:-1], edges[1:])
        cx = np.concatenate([[0.0], np.cumsum(dx)])
        cy = np.concatenate([[0.0], np.cumsum(dy)])
        sel = (t_eval >= piece.t0) & (t_eval <= piece.t1) & ~assigned
        if sel.any():
            tt = t_eval[sel]
            j = np.clip(np.searchsorted(edges, tt, side="right") - 1, 0, len(edges) - 2)
            ex, ey = _gl_xy(rule, s, piece, psi, edges[j], tt)
            out[sel, 0] = x + cx[j] + ex
            out[sel, 1] = y + cy[j] + ey
            out[sel, 2] = psi + s * _dpsi(rule, piece, tt)
            assigned |= sel
        x, y = x + cx[-1], y + cy[-1]
        psi = psi + s * float(_dpsi(rule, piece, piece.t1))
    if not assigned.all():
        out[~assigned, :3] = (x, y, psi)
    out[:, 3] = rule.v(t_eval)
    out[:, 4] = yaw_rate_at(rule, s, pieces, t_eval)
    return out


def yaw_rate_at(rule: Rule, s: int, pieces, t):
    t = np.asarray(t, dtype=float)
    out = np.zeros(t.shape)
    done = np.zeros(t.shape, bool)
    for piece in pieces:
        sel = (t >= piece.t0) & (t <= piece.t1) & ~done
        out[sel] = s * _w(rule, piece, t[sel])
        done |= sel
    return out


def integrate_exact(state, params, b, s, t_eval):
    """solve_ivp of the unlinearized rule. Returns (len(t_eval), 5): x, y, psi, v, yaw_rate."""
    rule = rule_from(state, params, b, s)
    return _ivp(state, rule, s, exact_pieces(rule), t_eval)


def integrate_chords(state, params, b, s, chords, t_eval):
    """solve_ivp of the rule with chord-interpolated yaw rate on T stretches."""
    rule = rule_from(state, params, b, s)
    return _ivp(state, rule, s, chord_pieces(rule, chords), t_eval)


def quad_exact(state, params, b, s, t_eval):
    """Gauss-Legendre quadrature of the unlinearized rule (fast; same output as integrate_exact)."""
    rule = rule_from(state, params, b, s)
    return _quad(state, rule, s, exact_pieces(rule), t_eval)


def quad_chords(state, params, b, s, chords, t_eval):
    rule = rule_from(state, params, b, s)
    return _quad(state, rule, s, chord_pieces(rule, chords), t_eval)


def integrate_basic(state, params, b, s, t_eval, method="ivp"):
    """The Basic Model (yaw rate s min(c / v, v / r_turn)) integrated numerically."""
    rule = basic_rule(state, params, b)
    pieces = basic_pieces(rule)
    if method == "ivp":
        return _ivp(state, rule, s, pieces, t_eval)
    return _quad(state, rule, s, pieces, t_eval)


def reference_segments(state, params, b, s):
    return rule_segments(rule_from(state, params, b, s))


def reference_kind(state, params, b, s):
    return kind_of(reference_segments(state, params, b, s))


def reference_admissible(state, params, b, s, rtol=ADMISSIBLE_RTOL) -> bool:
    rule = rule_from(state, params, b, s)
    if b == -1.0:
        return state.yaw_rate == 0.0
    E0 = min(rule.c / rule.v0**2, 1.0 / rule.R)
    return abs(rule.k0) <= E0 * (1.0 + rtol)


def yaw_limit(params, b, v0, fraction=1.0, s=1):
    """Yaw rate of a start at ``fraction`` of the admissible limit (s-frame sign convention)."""
    c = params.a_max * math.sqrt(max(0.0, 1.0 - b * b))
    return s * fraction * v0 * min(c / v0**2, 1.0 / params.r_turn)


# ----------------------------------------------------------------------------------------------------------
# The paper's Basic Model, eqs. (5)-(22), literally (s = +1, yaw_rate0 = 0); eq. 12 fixed as in MODEL-NOTES,
# eq. 21 sign fixed (see below).
# ----------------------------------------------------------------------------------------------------------
def basic_paper(state, params, b, t):
    """Literal transcription of eqs. 5-22.  Typos fixed: eq. 12 (t -> t_FR, -v0 t -> +v0 t) and eq. 21:
    the paper writes C_y,F = y0 - v0^2 (z cos psi0 - 2 sin psi0) / (a (z^2 + 4)), but eq. 18 has a leading
    minus, so y_F(0) = y0 needs C_y,F = y0 + ...  (checked by differentiation and numerically)."""
    t = np.clip(np.asarray(t, dtype=float), 0.0, None)
    a_hat, r_turn = params.a_max, params.r_turn
    x0, y0, psi0, v0 = state.x, state.y, state.psi, state.v
    a_lon = b * a_hat
    t_stop = -v0 / a_lon  # (7)
    t = np.minimum(t, t_stop)
    root = math.sqrt(1.0 - b * b)
    t_fr = max((math.sqrt(r_turn * a_hat * root) - v0) / a_lon, 0.0)  # (6)
    z = root / b  # (11)

    def v(tt):
        return a_lon * tt + v0  # (4)

    def psi_f(tt):
        return z * (np.log(v(tt)) - math.log(v0)) + psi0  # (9)

    c_psi_r = float(psi_f(t_fr)) - (0.5 * a_lon * t_fr**2 + v0 * t_fr) / r_turn  # (12), fixed

    def psi_r(tt):
        return (0.5 * a_lon * tt**2 + v0 * tt) / r_turn + c_psi_r  # (10)

    den = a_lon * (z * z + 4.0)
    c_xf = x0 - v0**2 * (z * math.sin(psi0) + 2 * math.cos(psi0)) / den  # (16)
    c_yf = y0 + v0**2 * (z * math.cos(psi0) - 2 * math.sin(psi0)) / den  # (21), sign fixed

    def x_f(tt, ps):
        return v(tt) ** 2 * (z * np.sin(ps) + 2 * np.cos(ps)) / den + c_xf  # (13)

    def y_f(tt, ps):
        return -(v(tt) ** 2) * (z * np.cos(ps) - 2 * np.sin(ps)) / den + c_yf  # (18), q_log = a_lon

    psi_fr = float(psi_f(t_fr))
    c_xr = float(x_f(t_fr, psi_fr)) - r_turn * math.sin(psi_fr)  # (17)
    c_yr = float(y_f(t_fr, psi_fr)) + r_turn * math.cos(psi_fr)  # (22)
    on_f = (t <= t_fr) & (t_fr > 0.0)
    tf = np.where(on_f, t, t_fr)
    with np.errstate(divide="ignore", invalid="ignore"):
        ps_f = psi_f(tf)
    ps = np.where(on_f, ps_f, psi_r(t))  # (8)
    x = np.where(on_f, x_f(tf, ps), r_turn * np.sin(ps) + c_xr)  # (14), (15)
    y = np.where(on_f, y_f(tf, ps), -r_turn * np.cos(ps) + c_yr)  # (19), (20)
    yaw = np.where(on_f, a_hat * root / v(tf), v(t) / r_turn)  # (5)
    return np.stack([x, y, ps, v(t), yaw], axis=1)


def mirror(states, about_psi: float, origin=(0.0, 0.0)):
    """Mirror (N, 5) states about the line through ``origin`` with heading ``about_psi``."""
    st = np.array(states, dtype=float, copy=True)
    cth, sth = math.cos(2 * about_psi), math.sin(2 * about_psi)
    dx, dy = st[..., 0] - origin[0], st[..., 1] - origin[1]
    st[..., 0] = origin[0] + cth * dx + sth * dy
    st[..., 1] = origin[1] + sth * dx - cth * dy
    st[..., 2] = 2 * about_psi - st[..., 2]
    st[..., 4] = -st[..., 4]
    return st


def rigid(states, dpsi: float, dx: float, dy: float, origin=(0.0, 0.0)):
    """Rotate (N, 5) states by dpsi about ``origin``, then translate by (dx, dy)."""
    st = np.array(states, dtype=float, copy=True)
    c, s = math.cos(dpsi), math.sin(dpsi)
    px, py = st[..., 0] - origin[0], st[..., 1] - origin[1]
    st[..., 0] = origin[0] + c * px - s * py + dx
    st[..., 1] = origin[1] + s * px + c * py + dy
    st[..., 2] = st[..., 2] + dpsi
    return st
