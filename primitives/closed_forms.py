"""Closed-form motion over one piece of constant acceleration: T (linear yaw rate), F (spiral), R (circle).

Every function returns the *local* displacement as a complex number ``dx + i dy`` in the frame of the piece's
start heading, for a left turn (the "s-frame": a right turn is the complex conjugate).  Inputs broadcast.

Symbols (all arrays of equal shape after broadcasting):
    v1 : [m/s] speed at the piece start;  a : [m/s^2] longitudinal acceleration (< 0 when braking)
    tau : [s] time since the piece start, 0 <= tau <= (time to stop)
"""

from __future__ import annotations

import numpy as np
from scipy.special import fresnel

# --- T: linear yaw rate  w(tau) = w1 + m tau  ------------------------------------------------------------------
# The Fresnel closed form is used where it is well conditioned.  Its weak spots are a nearly constant yaw rate
# (the quadratic heading term mu = |m| tau^2 / 2 -> 0: the Fresnel arguments grow and two large terms cancel)
# and a vertex of the heading parabola far outside the piece (|lambda|^3 >> mu^2).  There a double power series
# in the quadratic and the linear heading terms is used, on sub-pieces short enough that both terms are small
# (|lambda| <= 1, mu <= 0.05), so the series converges to machine precision with no cancellation.
_FRESNEL_MIN_QUADRATIC = 0.05  # [rad] smallest mu for the Fresnel form
_FRESNEL_CONDITION = 8.0e4  # largest |lambda|^3 / mu^2: keeps the Fresnel form's relative error below ~1e-12
_SERIES_MAX_LINEAR = 1.0  # [rad] |lambda| of one series sub-piece
_SERIES_MAX_QUADRATIC = 0.05  # [rad] mu of one series sub-piece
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


def _powers(z: np.ndarray, count: int) -> np.ndarray:
    """``(..., count)`` array of z**0 .. z**(count-1) (complex)."""
    out = np.empty(z.shape + (count,), dtype=complex)
    out[..., 0] = 1.0
    for k in range(1, count):
        out[..., k] = out[..., k - 1] * z
    return out


def _terms_needed(largest: float, available: int) -> int:
    """Fewest terms of sum x^k / k! whose first omitted term is below 1e-17 for |x| <= largest."""
    term, k = 1.0, 0
    while term > 1e-17 and k < available:
        k += 1
        term *= largest / k
    return max(k, 1)


def _linear_yaw_series(v1, a, w1, m, tau):
    """Series form of the T displacement, accurate where |w1 tau| <= 1 and |m| tau^2 / 2 <= 0.05."""
    lam = w1 * tau
    mu = 0.5 * m * tau * tau
    # Short steps (the common case when sampling) need far fewer terms than the worst case.
    n_lin = _terms_needed(float(np.max(np.abs(lam), initial=0.0)), _SERIES_LINEAR_TERMS)
    n_quad = _terms_needed(float(np.max(np.abs(mu), initial=0.0)), _SERIES_QUADRATIC_TERMS)
    p_lin = _powers(1j * lam, n_lin)
    p_quad = _powers(1j * mu, n_quad)
    sum_a = ((p_quad @ _SERIES_A[:n_quad, :n_lin]) * p_lin).sum(axis=-1)
    sum_b = ((p_quad @ _SERIES_B[:n_quad, :n_lin]) * p_lin).sum(axis=-1)
    return tau * (v1 * sum_a + a * tau * sum_b)


def _linear_yaw_fresnel(v1, a, w1, m, tau):
    """Fresnel form of the T displacement for m != 0 (paper eq. 37, written with complex exponentials)."""
    flip = m < 0.0  # mirror: exp(i(w1 s + m s^2/2)) = conj(exp(i(-w1 s - m s^2/2)))
    w1 = np.where(flip, -w1, w1)
    m = np.abs(m)
    scale = np.sqrt(np.pi * m)
    s1, c1 = fresnel(w1 / scale)
    s2, c2 = fresnel((w1 + m * tau) / scale)
    # J0 = int_0^tau exp(i theta), J1 = int_0^tau s exp(i theta); theta' = w1 + m s gives J1 from J0 exactly.
    vertex_phase = -0.5 * w1 * w1 / m
    j0 = np.sqrt(np.pi / m) * np.exp(1j * vertex_phase) * ((c2 - c1) + 1j * (s2 - s1))
    end_phase = w1 * tau + 0.5 * m * tau * tau
    j1 = ((np.exp(1j * end_phase) - 1.0) / 1j - w1 * j0) / m
    out = v1 * j0 + a * j1
    return np.where(flip, np.conj(out), out)


def linear_yaw_displacement(v1, a, w1, m, tau) -> np.ndarray:
    """Displacement with yaw rate ``w1 + m*tau`` [rad/s] and speed ``v1 + a*tau``.

    ``int_0^tau (v1 + a s) exp(i (w1 s + m s^2 / 2)) ds`` [m], complex.  Exact to ~1e-13 relative for every
    input, including m -> 0 (constant yaw rate), w1 = m = 0 (straight) and m < 0.
    """
    v1, a, w1, m, tau = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (v1, a, w1, m, tau)))
    out = np.zeros(v1.shape, dtype=complex)
    mu = 0.5 * np.abs(m) * tau * tau
    lam = np.abs(w1) * tau + np.abs(m) * tau * tau  # bound on the heading change over the piece
    fresnel_ok = (mu >= _FRESNEL_MIN_QUADRATIC) & (lam**3 <= _FRESNEL_CONDITION * mu * mu)
    if fresnel_ok.any():
        out[fresnel_ok] = _linear_yaw_fresnel(v1[fresnel_ok], a[fresnel_ok], w1[fresnel_ok], m[fresnel_ok],
                                              tau[fresnel_ok])
    series = ~fresnel_ok
    if series.any():
        out[series] = _subdivided_series(v1[series], a[series], w1[series], m[series], tau[series],
                                         lam[series], mu[series])
    return out


def _subdivided_series(v1, a, w1, m, tau, lam, mu):
    """Series form on equal sub-pieces, each within the series' accuracy region; summed with rotation."""
    pieces = np.maximum(1, np.ceil(np.maximum(lam / _SERIES_MAX_LINEAR,
                                              np.sqrt(mu / _SERIES_MAX_QUADRATIC)))).astype(np.int64)
    if np.all(pieces == 1):
        return _linear_yaw_series(v1, a, w1, m, tau)
    owner = np.repeat(np.arange(pieces.size), pieces)
    first = np.cumsum(pieces) - pieces
    index = np.arange(owner.size) - first[owner]  # sub-piece number within its piece
    step = (tau / pieces)[owner]
    start = index * step
    w_start = w1[owner] + m[owner] * start
    v_start = v1[owner] + a[owner] * start
    phase_start = w1[owner] * start + 0.5 * m[owner] * start * start
    local = _linear_yaw_series(v_start, a[owner], w_start, m[owner], step)
    rotated = np.exp(1j * phase_start) * local
    return np.bincount(owner, rotated.real, pieces.size) + 1j * np.bincount(owner, rotated.imag, pieces.size)


def linear_yaw_heading(w1, m, tau) -> np.ndarray:
    """Heading change [rad] of a T piece: ``w1 tau + m tau^2 / 2``."""
    return w1 * tau + 0.5 * m * tau * tau


# --- F: yaw rate on the friction circle  w = c / v, heading psi1 + z ln(v / v1)  -------------------------------


def friction_log_speed(v1, a, tau) -> np.ndarray:
    """``ln(v(tau) / v1)`` [-], computed with log1p for short pieces; -inf at the stop, 0 for tau = 0."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(tau > 0.0, np.log1p(np.maximum(a * tau / v1, -1.0)), 0.0)


def friction_heading(z, log_speed) -> np.ndarray:
    """Heading change [rad] on F: ``z ln(v/v1)``; 0 for z = 0 (b = -1, straight) even at the stop."""
    with np.errstate(invalid="ignore"):
        return np.where(z == 0.0, 0.0, z * log_speed)


def friction_displacement(v1, a, z, log_speed) -> np.ndarray:
    """Displacement on F (paper eq. 41): ``v1^2/a * (exp((2 + i z) w) - 1) / (2 + i z)``, w = ln(v/v1).

    z = sqrt(1 - b^2) / b [-].  With z = 0 this is straight braking, exact up to and at the stop.
    """
    x = 2.0 * log_speed
    y = friction_heading(z, log_speed)
    # complex expm1 without cancellation: e^{x+iy} - 1 = expm1(x) cos y - 2 sin^2(y/2) + i e^x sin y
    expm1_c = (np.expm1(x) * np.cos(y) - 2.0 * np.sin(0.5 * y) ** 2) + 1j * (np.exp(x) * np.sin(y))
    return (v1 * v1 / a) * expm1_c / (2.0 + 1j * z)


# --- R: circle of radius r_turn  ---------------------------------------------------------------------------------


def radius_heading(v1, a, r_turn, tau) -> np.ndarray:
    """Heading change [rad] on R: ``(v1 tau + a tau^2 / 2) / r_turn``."""
    return (v1 * tau + 0.5 * a * tau * tau) / r_turn


def radius_displacement(r_turn, heading_change) -> np.ndarray:
    """Displacement on R (paper eq. 45): ``r (sin phi + i (1 - cos phi))``, written without cancellation."""
    return r_turn * (np.sin(heading_change) + 2j * np.sin(0.5 * heading_change) ** 2)
