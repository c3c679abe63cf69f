"""Exponential control barrier functions for ellipsoidal inter-agent safety (48)-(61)."""

from __future__ import annotations

import numba as nb
import numpy as np

WORST_CASE = 0
ESTIMATE = 1
MARGIN_MODES = {"worst_case": WORST_CASE, "estimate": ESTIMATE}

ACCELERATION = 0
LITERAL = 1
INPUT_FORMS = {"acceleration": ACCELERATION, "literal": LITERAL}


def pole_placement_gains(poles) -> np.ndarray:
    """K of (51)-(52) placing the eigenvalues of A_s = F_s - G_s K at ``poles``.

    A_s is in controllable canonical form (13), so its characteristic polynomial is
    s^n + K_{n-1} s^{n-1} + ... + K_0 and K holds the coefficients of prod(s - p),
    lowest order first. Poles -1, -2 give K = [2, 3] (Sec. 4.2).

    Raises
    ------
    ValueError
        If a pole is not strictly in the left half plane or complex poles are unpaired.
    """
    poles = np.asarray(poles, dtype=complex)
    if np.any(poles.real >= 0.0):
        raise ValueError("ECBF poles must have negative real parts (A_s Hurwitz)")
    coeffs = np.poly(poles)
    if np.max(np.abs(coeffs.imag)) > 1e-9:
        raise ValueError("complex ECBF poles must come in conjugate pairs")
    return coeffs.real[1:][::-1].copy()


def hocbf_gains(gamma) -> np.ndarray:
    """K of (51) for the classical high-order CBF of relative degree 2 with linear class-K
    functions (Xiao & Belta 2019): psi_1 = h_dot + g1 h, and psi_1_dot + g2 psi_1 >= 0,
    i.e. h_ddot + (g1 + g2) h_dot + g1 g2 h >= 0: K = [g1 g2, g1 + g2] (``gamma`` =
    (g1, g2) > 0, 1/s). The same rows as the ECBF with poles -g1, -g2
    (:func:`pole_placement_gains`); only the start set differs (psi_1(0) >= 0 asks for
    g1, where the ECBF's invariant set asks for the faster pole, erratum 14).
    """
    g1, g2 = (float(g) for g in gamma)
    if not (g1 > 0.0 and g2 > 0.0):
        raise ValueError("HOCBF class-K gains must be positive")
    return np.array([g1 * g2, g1 + g2])


def downwash_metric(scale: float) -> np.ndarray:
    """Diagonal of (Lambda^-1)^2 for Lambda = diag(1, 1, l) of (7)."""
    return np.array([1.0, 1.0, 1.0 / scale**2])


@nb.njit(cache=True, inline="always")
def barrier(x_i, x_j, metric, safe_distance):
    """h_ij = x_ij^T (Lambda^-1)^2 x_ij - D_s^2 of (48), x_ij = x_i - x_j.

    ``metric`` is diag (Lambda^-1)^2 (:func:`downwash_metric`).
    """
    s = -(safe_distance**2)
    for k in range(3):
        s += metric[k] * (x_i[k] - x_j[k]) ** 2
    return s


@nb.njit(cache=True, inline="always")
def margin_of_barrier(h, safe_distance):
    """||Lambda^-1 x_ij|| - D_s, m, from h_ij of (48): the one form in which every pair
    margin is reported and stored (the recorder's log and metrics, the station's record,
    the views); negative is a collision."""
    return np.sqrt(h + safe_distance * safe_distance) - safe_distance


@nb.njit(cache=True, inline="always")
def barrier_rate(x_i, x_j, v_i, v_j, metric):
    """dh_ij/dt = 2 x_ij^T (Lambda^-1)^2 v_ij of (53)."""
    s = 0.0
    for k in range(3):
        s += metric[k] * (x_i[k] - x_j[k]) * (v_i[k] - v_j[k])
    return 2.0 * s


@nb.njit(cache=True, forceinline=False)
def pair_barriers(x, v, pair_i, pair_j, metric, safe_distance, h_out, hdot_out):
    """h (48) and h_dot (53) of the listed follower pairs, into ``h_out``, ``hdot_out``.

    x, v : (N, 3); pair_i, pair_j : (P,) int indices (the safe-start check uses it on the
    pairs a k-d tree finds close).
    """
    for p in range(pair_i.shape[0]):
        i, j = pair_i[p], pair_j[p]
        h_out[p] = barrier(x[i], x[j], metric, safe_distance)
        hdot_out[p] = barrier_rate(x[i], x[j], v[i], v[j], metric)


@nb.njit(cache=True, forceinline=False)
def ellipsoidal_distances(x, pair_i, pair_j, metric, out):
    """||Lambda^-1 x_ij|| of the listed pairs at every sample: sqrt of the barrier (48)
    with D_s = 0, the same function the filter and the recorder use.

    x : (T, N, 3) positions, m; pair_i, pair_j : (P,) follower indices; out : (T, P)
    """
    for s in range(x.shape[0]):
        for p in range(pair_i.shape[0]):
            out[s, p] = np.sqrt(barrier(x[s, pair_i[p]], x[s, pair_j[p]], metric, 0.0))


@nb.njit(cache=True, inline="always")
def barrier_curvature(v_i, v_j, metric):
    """2 v_ij^T (Lambda^-1)^2 v_ij, the input-free part of (54)."""
    s = 0.0
    for k in range(3):
        s += metric[k] * (v_i[k] - v_j[k]) ** 2
    return 2.0 * s


@nb.njit(cache=True, inline="always")
def ecbf_row(
    x_i,
    v_i,
    x_j,
    v_j,
    drag_i,
    drag_j,
    metric,
    safe_distance,
    gain_h,
    gain_hdot,
    share,
    disturbance_term,
    delta_hat_i,
    row,
):
    """Follower i's share of the pairwise ECBF constraint, (56)-(60), normalized.

    The pair constraint (59) A_ij (y_i - y_j) <= b_bar_ij, with A_ij = -2 x_ij^T (Lambda^-1)^2,

        b0_ij = K [h, h_dot] + 2 v_ij^T (Lambda^-1)^2 v_ij - A_ij (rho_i v_i - rho_j v_j)

    and b_bar_ij = b0_ij - 2 ||A_ij|| * disturbance_term (58), is split by (60) into
    A_ij y_i <= share * b_bar_ij - A_ij Delta_hat_i. ``disturbance_term`` is Delta_bar
    (worst case, (58)) or zeta_1 with the own estimate Delta_hat_i added (erratum 6;
    pass zeros for the worst case). y is u (literal) or u + g_bar: g_bar cancels in
    the pair difference (erratum 5).

    Parameters
    ----------
    x_i, v_i, x_j, v_j : (3,) positions (m) and velocities (m/s)
    drag_i, drag_j : (3,) rho of each follower
    metric : (3,) diag (Lambda^-1)^2
    safe_distance : D_s, m
    gain_h, gain_hdot : K = [K_0, K_1] of (51)
    share : alpha_i / (alpha_i + alpha_j) of (60)
    disturbance_term : Delta_bar or zeta_1, m/s^2
    delta_hat_i : (3,) own disturbance estimate (zeros in the worst-case mode)
    row : (4,) receives the unit normal (3) and the right-hand side (last entry)

    Returns
    -------
    float
        ||A_ij||; 0 when the two vehicles coincide (the row is then 0 <= rhs).
    """
    a0 = -2.0 * metric[0] * (x_i[0] - x_j[0])
    a1 = -2.0 * metric[1] * (x_i[1] - x_j[1])
    a2 = -2.0 * metric[2] * (x_i[2] - x_j[2])
    h = barrier(x_i, x_j, metric, safe_distance)
    hdot = barrier_rate(x_i, x_j, v_i, v_j, metric)
    curvature = barrier_curvature(v_i, v_j, metric)
    drag_diff = (
        a0 * (drag_i[0] * v_i[0] - drag_j[0] * v_j[0])
        + a1 * (drag_i[1] * v_i[1] - drag_j[1] * v_j[1])
        + a2 * (drag_i[2] * v_i[2] - drag_j[2] * v_j[2])
    )
    norm = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    b0 = gain_h * h + gain_hdot * hdot + curvature - drag_diff
    rhs = share * (b0 - 2.0 * norm * disturbance_term)
    rhs -= a0 * delta_hat_i[0] + a1 * delta_hat_i[1] + a2 * delta_hat_i[2]
    if norm > 0.0:
        row[0], row[1], row[2], row[3] = a0 / norm, a1 / norm, a2 / norm, rhs / norm
    else:
        row[0], row[1], row[2], row[3] = 0.0, 0.0, 0.0, rhs
    return norm
