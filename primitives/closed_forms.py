"""Closed-form motion over one piece of constant acceleration: T (linear yaw rate), F (spiral), R (circle).

Scalar numba functions, called from the piece-table kernels (pieces.py).  Every displacement is the *local*
displacement as a complex number ``dx + i dy`` in the frame of the piece's start heading, for a left turn (the
"s-frame": a right turn is the complex conjugate).

Symbols:
    v1 : [m/s] speed at the piece start;  a : [m/s^2] longitudinal acceleration (< 0 when braking)
    tau : [s] time since the piece start, 0 <= tau <= (time to stop)
"""

from __future__ import annotations

import math

import numpy as np

from .compiled import njit

# --- T: linear yaw rate  w(tau) = w1 + m tau  ------------------------------------------------------------------
# A double power series in the quadratic (mu = m tau^2 / 2) and the linear (lambda = w1 tau) heading terms, on
# equal sub-pieces short enough that both are small (|lambda| <= 1, |mu| <= 0.05): there it converges to machine
# precision with no cancellation, for every input (m -> 0, w1 = m = 0, m < 0), which the Fresnel closed form
# (paper eq. 37) cannot offer near a constant yaw rate.  Sampling steps are nearly always one sub-piece.
_SERIES_MAX_LINEAR = 1.0  # [rad] |lambda| of one series sub-piece
_SERIES_MAX_QUADRATIC = 0.05  # [rad] |mu| of one series sub-piece
_SERIES_QUADRATIC_TERMS = 9  # 0.05^9 / 9! < 1e-17
_SERIES_LINEAR_TERMS = 19  # 1 / (18! * 19) < 1e-17


def _series_coefficients() -> tuple[np.ndarray, np.ndarray]:
    """Coefficients A[n, j] = 1/(n! j! (2n+j+1)), B[n, j] = 1/(n! j! (2n+j+2)) of the double series."""
    n = np.arange(_SERIES_QUADRATIC_TERMS)[:, None]
    j = np.arange(_SERIES_LINEAR_TERMS)[None, :]
    log_fact = np.concatenate(([0.0], np.cumsum(np.log(np.arange(1, 40)))))
    inv_fact = np.exp(-(log_fact[n] + log_fact[j]))
    return inv_fact / (2 * n + j + 1), inv_fact / (2 * n + j + 2)


_SERIES_A, _SERIES_B = _series_coefficients()


def _term_limits(count: int) -> np.ndarray:
    """limits[k-1] = largest |x| for which k terms of sum x^k / k! suffice: x^k / k! <= 1e-17 (the first left out)."""
    k = np.arange(1, count + 1)
    log_fact = np.cumsum(np.log(k))
    return np.exp((np.log(1e-17) + log_fact) / k)


_TERM_LIMITS = _term_limits(_SERIES_LINEAR_TERMS)


@njit(error_model="numpy")
def _terms_needed(largest: float, available: int) -> int:
    """Fewest terms of sum x^k / k! (at most ``available``) that reach 1e-17 relative for |x| <= largest."""
    k = 1
    while k < available and largest > _TERM_LIMITS[k - 1]:
        k += 1
    return k


@njit(error_model="numpy")
def _linear_yaw_series(v1: float, a: float, w1: float, m: float, tau: float) -> complex:
    """``int_0^tau (v1 + a s) exp(i (w1 s + m s^2 / 2)) ds`` [m] where |w1 tau| <= 1 and |m| tau^2 / 2 <= 0.05."""
    lam = w1 * tau
    mu = 0.5 * m * tau * tau
    n_lin = _terms_needed(abs(lam), _SERIES_LINEAR_TERMS)
    n_quad = _terms_needed(abs(mu), _SERIES_QUADRATIC_TERMS)
    # Horner in both variables; lam and mu enter as i*lam, i*mu, so each step is a real rotation by 90 degrees
    a_re = a_im = b_re = b_im = 0.0
    for n in range(n_quad - 1, -1, -1):
        ra_re = ra_im = rb_re = rb_im = 0.0
        for j in range(n_lin - 1, -1, -1):
            ra_re, ra_im = _SERIES_A[n, j] - ra_im * lam, ra_re * lam
            rb_re, rb_im = _SERIES_B[n, j] - rb_im * lam, rb_re * lam
        a_re, a_im = ra_re - a_im * mu, ra_im + a_re * mu
        b_re, b_im = rb_re - b_im * mu, rb_im + b_re * mu
    sum_a = complex(a_re, a_im)
    sum_b = complex(b_re, b_im)
    return tau * (v1 * sum_a + a * tau * sum_b)


@njit(error_model="numpy")
def linear_yaw_displacement(v1: float, a: float, w1: float, m: float, tau: float) -> complex:
    """Displacement [m] with yaw rate ``w1 + m*tau`` [rad/s] and speed ``v1 + a*tau``, complex, s-frame.

    ``int_0^tau (v1 + a s) exp(i (w1 s + m s^2 / 2)) ds``, exact to a few ulp (relative) for every input.
    """
    bound = abs(w1) * tau + abs(m) * tau * tau  # bound on the heading change over the piece
    quadratic = 0.5 * abs(m) * tau * tau
    pieces = max(1, int(math.ceil(max(bound / _SERIES_MAX_LINEAR, math.sqrt(quadratic / _SERIES_MAX_QUADRATIC)))))
    if pieces == 1:
        return _linear_yaw_series(v1, a, w1, m, tau)
    step = tau / pieces
    out = 0j
    for k in range(pieces):
        start = k * step
        phase = w1 * start + 0.5 * m * start * start
        local = _linear_yaw_series(v1 + a * start, a, w1 + m * start, m, step)
        out += complex(math.cos(phase), math.sin(phase)) * local
    return out


@njit(error_model="numpy")
def linear_yaw_heading(w1: float, m: float, tau: float) -> float:
    """Heading change [rad] of a T piece: ``w1 tau + m tau^2 / 2``."""
    return w1 * tau + 0.5 * m * tau * tau


# --- F: yaw rate on the friction circle  w = c / v, heading psi1 + z ln(v / v1)  -------------------------------


@njit(error_model="numpy")
def friction_log_speed(v1: float, a: float, tau: float) -> float:
    """``ln(v(tau) / v1)`` [-], computed with log1p for short pieces; -inf at the stop, 0 for tau = 0."""
    if tau <= 0.0:
        return 0.0
    return math.log1p(max(a * tau / v1, -1.0))


@njit(error_model="numpy")
def friction_heading(z: float, log_speed: float) -> float:
    """Heading change [rad] on F: ``z ln(v/v1)``; 0 for z = 0 (b = -1, straight) even at the stop."""
    return 0.0 if z == 0.0 else z * log_speed


@njit(error_model="numpy")
def friction_displacement(v1: float, a: float, z: float, log_speed: float) -> complex:
    """Displacement [m] on F (paper eq. 41): ``v1^2/a * (exp((2 + i z) w) - 1) / (2 + i z)``, w = ln(v/v1).

    z = sqrt(1 - b^2) / b [-].  With z = 0 this is straight braking, exact up to and at the stop.
    """
    x = 2.0 * log_speed
    y = friction_heading(z, log_speed)
    half = math.sin(0.5 * y)
    # complex expm1 without cancellation: e^{x+iy} - 1 = expm1(x) cos y - 2 sin^2(y/2) + i e^x sin y
    expm1_c = complex(math.expm1(x) * math.cos(y) - 2.0 * half * half, math.exp(x) * math.sin(y))
    return (v1 * v1 / a) * expm1_c / complex(2.0, z)


# --- R: circle of radius r_turn  ---------------------------------------------------------------------------------


@njit(error_model="numpy")
def radius_heading(v1: float, a: float, r_turn: float, tau: float) -> float:
    """Heading change [rad] on R: ``(v1 tau + a tau^2 / 2) / r_turn``."""
    return (v1 * tau + 0.5 * a * tau * tau) / r_turn


@njit(error_model="numpy")
def radius_displacement(r_turn: float, heading_change: float) -> complex:
    """Displacement [m] on R (paper eq. 45): ``r (sin phi + i (1 - cos phi))``, written without cancellation."""
    half = math.sin(0.5 * heading_change)
    return r_turn * complex(math.sin(heading_change), 2.0 * half * half)


# --- T, exact rule: curvature k1 + rho tau, speed v1 + a tau, so yaw rate quadratic and heading cubic  ----------
# The displacement int_0^tau (v1 + a s) exp(i phi(s)) ds with phi(s) = w1 s + m s^2 / 2 + q s^3 / 3 (w1 = v1 k1,
# m = a k1 + rho v1, q = a rho).  On a sub-piece of length h write s = h u, phi = lam u + mu u^2 + nu u^3; the
# Taylor coefficients of E(u) = exp(i phi) obey E' = i phi' E, i.e. the three-term recurrence
#     (k + 1) e_{k+1} = i (lam e_k + 2 mu e_{k-1} + 3 nu e_{k-2}),  e_0 = 1,
# and int_0^1 (v + a h u) E(u) h du = h sum_k e_k (v / (k + 1) + a h / (k + 2)).  Sub-pieces are short enough
# (|lam| <= 1, |mu| <= 0.25, |nu| <= 0.05) that the heading varies by at most 1.3 rad on each: the integral is
# then at least cos(1.3) times the distance, every term is bounded by the majorant series (the same recurrence
# on |lam|, |mu|, |nu|, which sums to at most e^1.3), so there is no cancellation, and summing until the
# majorant's last three coefficients are below 1e-17 reaches machine precision (about 20 terms at the limits,
# fewer for the short steps between samples).
_EXACT_MAX_LINEAR = 1.0  # [rad] |lam| of one sub-piece
_EXACT_MAX_QUADRATIC = 0.25  # [rad] |mu|
_EXACT_MAX_CUBIC = 0.05  # [rad] |nu|
_EXACT_MAX_TERMS = 60  # never reached within the limits above (the majorant stops the sum near 25)
_EXACT_TOLERANCE = 1e-17
_INVERSE = 1.0 / np.arange(1.0, _EXACT_MAX_TERMS + 3.0)  # _INVERSE[k] = 1 / (k + 1)


@njit(error_model="numpy")
def _cubic_phase_series(v: float, a: float, lam: float, mu: float, nu: float, h: float) -> complex:
    """``int_0^h (v + a s) exp(i (lam (s/h) + mu (s/h)^2 + nu (s/h)^3)) ds`` [m] for small lam, mu, nu [rad]."""
    lam_abs, mu2_abs, nu3_abs = abs(lam), 2.0 * abs(mu), 3.0 * abs(nu)
    growth = lam_abs + mu2_abs + nu3_abs
    ah = a * h
    # e_k, e_{k-1}, e_{k-2} as (re, im) pairs and the majorant's c_k, c_{k-1}, c_{k-2}
    e0_re, e0_im, e1_re, e1_im, e2_re, e2_im = 1.0, 0.0, 0.0, 0.0, 0.0, 0.0
    c0, c1, c2 = 1.0, 0.0, 0.0
    total_re = v + 0.5 * ah
    total_im = 0.0
    k = 0
    while k < _EXACT_MAX_TERMS:
        inv = _INVERSE[k]
        s_re = lam * e0_re + 2.0 * mu * e1_re + 3.0 * nu * e2_re
        s_im = lam * e0_im + 2.0 * mu * e1_im + 3.0 * nu * e2_im
        # e_{k+1} = i s / (k + 1)
        e0_re, e0_im, e1_re, e1_im, e2_re, e2_im = -s_im * inv, s_re * inv, e0_re, e0_im, e1_re, e1_im
        c0, c1, c2 = (lam_abs * c0 + mu2_abs * c1 + nu3_abs * c2) * inv, c0, c1
        k += 1
        weight = v * _INVERSE[k] + ah * _INVERSE[k + 1]
        total_re += e0_re * weight
        total_im += e0_im * weight
        # the majorant's next terms shrink at least by half once k + 1 >= 2 growth: its tail is below 2 (c0 + c1 + c2)
        if c0 + c1 + c2 < _EXACT_TOLERANCE and k + 1 >= 2.0 * growth:
            break
    return complex(total_re * h, total_im * h)


@njit(error_model="numpy")
def exact_t_heading(v1: float, a: float, k1: float, rho: float, tau: float) -> float:
    """Heading change [rad] of an exact T piece: ``v1 k1 tau + (a k1 + rho v1) tau^2 / 2 + a rho tau^3 / 3``."""
    return tau * (v1 * k1 + tau * (0.5 * (a * k1 + rho * v1) + tau * (a * rho / 3.0)))


@njit(error_model="numpy")
def exact_t_displacement(v1: float, a: float, k1: float, rho: float, tau: float) -> complex:
    """Displacement [m] of an exact T piece (curvature ``k1 + rho s`` [1/m], speed ``v1 + a s``), complex, s-frame.

    ``int_0^tau (v1 + a s) exp(i phi(s)) ds`` with the cubic heading phi of :func:`exact_t_heading`, exact to a
    few ulp (relative) for every input (the series above on equal sub-pieces).
    """
    w1 = v1 * k1
    m = a * k1 + rho * v1
    q = a * rho
    # bounds over [0, tau] of |yaw rate| and |its derivative|, hence of lam, mu, nu on n sub-pieces
    yaw_bound = abs(w1) + abs(m) * tau + abs(q) * tau * tau
    slope_bound = abs(m) + 2.0 * abs(q) * tau
    linear = yaw_bound * tau
    quadratic = 0.5 * slope_bound * tau * tau
    cubic = abs(q) * tau * tau * tau / 3.0
    pieces = max(
        1.0,
        math.ceil(
            max(
                linear / _EXACT_MAX_LINEAR,
                math.sqrt(quadratic / _EXACT_MAX_QUADRATIC),
                np.cbrt(cubic / _EXACT_MAX_CUBIC),
            )
        ),
    )
    n = int(pieces)
    h = tau / n
    h2 = h * h
    if n == 1:
        return _cubic_phase_series(v1, a, w1 * h, 0.5 * m * h2, q * h2 * h / 3.0, h)
    out = 0j
    for j in range(n):
        start = j * h
        v = v1 + a * start
        k = k1 + rho * start
        phase = exact_t_heading(v1, a, k1, rho, start)
        local = _cubic_phase_series(v, a, v * k * h, 0.5 * (a * k + rho * v) * h2, q * h2 * h / 3.0, h)
        out += complex(math.cos(phase), math.sin(phase)) * local
    return out
