"""Linear extended state observer (17)-(20), one per follower and axis.

Per axis the ESO (17) is the linear system

    d/dt [x_hat, v_hat, D_hat] = F [x_hat, v_hat, D_hat] + G_x x + G_w w,
    F = [[-3w, 1, 0], [-3w^2, 0, 1], [-w^3, 0, 0]], G_x = [3w, 3w^2, w^3], G_w = [0, 1, 0],

driven by the measured position x and the known part of the acceleration
w = u + g_bar + rho v. The controller samples at dt with a zero-order hold, so we use the
exact discretization of this system for inputs held over a period: unconditionally
stable and exact for piecewise-constant inputs, no dt restriction from the observer.
"""

from __future__ import annotations

import functools

import numba as nb
import numpy as np
from scipy.linalg import expm


def eso_matrices(omega: float) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time matrices of the ESO (17) for one axis with bandwidth ``omega`` (rad/s).

    Returns
    -------
    F : (3, 3)
    G : (3, 2), columns for the measured position x and the known acceleration w
    """
    w = float(omega)
    F = np.array([[-3.0 * w, 1.0, 0.0], [-3.0 * w**2, 0.0, 1.0], [-(w**3), 0.0, 0.0]])
    G = np.array([[3.0 * w, 0.0], [3.0 * w**2, 1.0], [w**3, 0.0]])
    return F, G


def eso_discretization(omega: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization of (17) for every follower and axis.

    Parameters
    ----------
    omega : (N, 3) bandwidths, rad/s
    dt : float, control period, s

    Returns
    -------
    phi : (N, 3, 3, 3) state transition per follower and axis
    gamma : (N, 3, 3, 2) input matrices (columns x, w)
    """
    n = omega.shape[0]
    phi = np.zeros((n, 3, 3, 3))
    gamma = np.zeros((n, 3, 3, 2))
    for i in range(n):
        for k in range(3):
            phi[i, k], gamma[i, k] = _zoh(float(omega[i, k]), float(dt))
    return phi, gamma


@functools.lru_cache(maxsize=4096)
def _zoh(w: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One axis's (phi, gamma): remembered, since teams (and sweeps) share bandwidths."""
    F, G = eso_matrices(w)
    block = np.zeros((5, 5))
    block[:3, :3] = F
    block[:3, 3:] = G
    e = expm(block * dt)
    phi, gamma = e[:3, :3].copy(), e[:3, 3:].copy()
    phi.flags.writeable = gamma.flags.writeable = False  # shared: copied out, never changed
    return phi, gamma


@nb.njit(cache=True, forceinline=False)
def _lower_gamma_ratio(order, x):
    """P(order, x) = (1 / (order-1)!) int_0^x s^(order-1) e^-s ds, the regularized lower
    incomplete gamma function for a small integer order, without cancellation."""
    if x < 1.0:
        # e^-x sum_{m >= order} x^m / m!: every term positive, converges fast for x < 1.
        term = 1.0
        for m in range(1, order + 1):
            term *= x / m
        total = 0.0
        m = order
        while term > 1e-18 * total:
            total += term
            m += 1
            term *= x / m
        return np.exp(-x) * total
    # 1 - e^-x sum_{m < order} x^m / m!: P >= P(order, 1) here, little cancellation.
    term = 1.0
    partial = 0.0
    for m in range(order):
        partial += term
        term *= x / (m + 1)
    return 1.0 - np.exp(-x) * partial


@nb.njit(cache=True, forceinline=False)
def eso_discretize(omega, dt, phi, gamma):
    """The zero-order-hold discretization of (17) for one follower and any period, in
    compiled code (a real tick's dt varies; :func:`eso_discretization` is its cached
    counterpart for a fixed period).

    F has the triple eigenvalue -w, so N = F + w I is nilpotent (N^3 = 0) and
    e^(F T) = e^(-w T) (I + N T + N^2 T^2 / 2); the input matrix is
    int_0^T e^(F s) ds G = sum_k N^k c_k G with c_k = int_0^T e^(-w s) s^k / k! ds =
    P(k + 1, w T) / w^(k + 1). Measured against a 60-digit ``expm`` of the augmented
    matrix: within 3e-14 of each row's largest entry for w T <= 6 (a design has w T <= 0.2).

    Parameters
    ----------
    omega : (3,) bandwidths per axis, rad/s (> 0)
    dt : float, period, s
    phi : (3, 3, 3), gamma : (3, 3, 2) receive the matrices per axis
    """
    for k in range(3):
        w = 1.0 * omega[k]  # float even for an integer array
        w2, w3 = w * w, w * w * w
        # N and N^2 written out (no allocation: this runs inside the loop's compiled code).
        nil = ((-2.0 * w, 1.0, 0.0), (-3.0 * w2, w, 1.0), (-w3, 0.0, w))
        nil2 = ((w2, -w, 1.0), (2.0 * w3, -2.0 * w2, 2.0 * w), (w2 * w2, -w3, w2))
        g_x = (3.0 * w, 3.0 * w2, w3)  # the input column of x; that of w is e_2
        decay = np.exp(-w * dt)
        c0 = _lower_gamma_ratio(1, w * dt) / w
        c1 = _lower_gamma_ratio(2, w * dt) / w2
        c2 = _lower_gamma_ratio(3, w * dt) / w3
        for r in range(3):
            gx = 0.0
            for c in range(3):
                eye = 1.0 if r == c else 0.0
                phi[k, r, c] = decay * (eye + nil[r][c] * dt + 0.5 * nil2[r][c] * dt * dt)
                gx += (eye * c0 + nil[r][c] * c1 + nil2[r][c] * c2) * g_x[c]
            gamma[k, r, 0] = gx
            gamma[k, r, 1] = (1.0 if r == 1 else 0.0) * c0 + nil[r][1] * c1 + nil2[r][1] * c2


def eso_error_bound(rate_bound: float, omega_min: float) -> float:
    """zeta_1 of (20): ultimate bound of |Delta - Delta_hat|, m/s^2 (erratum 6).

    The transfer from dDelta/dt to the estimation error is
    (s^2 + 3ws + 3w^2) / (s + w)^3, whose impulse response is positive, so its L1 norm
    is its DC gain 3/w and ``zeta_1 = 3 Delta_dot_bar / w``.
    """
    return 3.0 * rate_bound / omega_min


def eso_settling_time(omega_min: float) -> float:
    """T_1 of (20): after about 10/w the triple pole at -w has decayed by e^-10 (s)."""
    return 10.0 / omega_min


@nb.njit(cache=True, inline="always")
def eso_update(state, phi, gamma, x_meas, w_known):
    """Advance one follower's ESO by one control period, in place.

    Parameters
    ----------
    state : (3, 3) per axis [x_hat, v_hat, Delta_hat]
    phi : (3, 3, 3), gamma : (3, 3, 2) from :func:`eso_discretization` for this follower
    x_meas : (3,) position measured at the start of the period, m
    w_known : (3,) u + g_bar + rho v held over the period, m/s^2
    """
    for k in range(3):
        s0, s1, s2 = state[k, 0], state[k, 1], state[k, 2]
        for r in range(3):
            state[k, r] = (
                phi[k, r, 0] * s0
                + phi[k, r, 1] * s1
                + phi[k, r, 2] * s2
                + gamma[k, r, 0] * x_meas[k]
                + gamma[k, r, 1] * w_known[k]
            )
