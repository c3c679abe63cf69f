"""Braking-distance barriers (``safety.method = "braking"``), (B1)-(B7) of docs/safety-methods.md.

The paper's ECBF (48)-(61) ignores the input box when it shapes the barrier, so a crowded
team can reach states where no command in the box satisfies every row. The braking
barrier (after Wang, Ames & Egerstedt's safety barrier certificates) is built on the
distance left to stop at a deceleration the box can always give:

    h_B = sqrt(2 beta (d - D_s)) + d_dot                                       (B1)

with d = ||Lambda^-1 x_ij|| (the downwash metric) and beta the braking authority of the
pair (B3). h_B >= 0 says the closing speed -d_dot can still be braked to zero before
d = D_s. The row imposes dh_B/dt >= -kappa h_B (B2): linear in the commands, split
between the two followers by their authorities (B4), and against walls and obstacles
with the follower's authority alone (B5)-(B6). While h_B >= 0, braking away from the
other at the box's corner satisfies the row (the proof and its limits: docs/design.md),
so a row never asks for more than the box can give on its own.

Methods (``FollowerDesign.method``): ECBF (the paper's rows) or BRAKING (these).

Every row has the form of :func:`safehull.control.ecbf.ecbf_row`: a unit normal on the
acceleration y and a right-hand side, written into the same buffer.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from safehull.control.apf import APF
from safehull.control.barriers import WALL, closest_point
from safehull.control.bvc import BVC
from safehull.control.central import CENTRAL
from safehull.control.ecbf import LITERAL

ECBF = 0
BRAKING = 1
#: The law's rows for each safety.method: the classical HOCBF's are the ECBF's (its gains
#: from its class-K functions, control.ecbf.hocbf_gains); the centralized filter's are the
#: team QP's (control.central).
SAFETY_METHODS = {
    "ecbf": ECBF,
    "hocbf": ECBF,
    "braking": BRAKING,
    "apf": APF,
    "bvc": BVC,
    "centralized": CENTRAL,
}

#: d - D_s below this (m) is treated as this in (B1)'s square root: the barrier is not
#: defined inside the unsafe set, and the row there must stay finite.
MIN_GAP = 1e-9


@nb.njit(cache=True, inline="always")
def axis_authority(alpha, gravity, literal, k):
    """a_ik: the acceleration follower i's box gives along axis k either way, m/s^2.

    In the acceleration form the box is |y_k| <= alpha on y = u + g_bar; in the literal
    form it is on u, so an axis that carries gravity keeps alpha - |g_k| (the scenario
    refuses alpha < g there).
    """
    return alpha - abs(gravity[k]) if literal else alpha


@nb.njit(cache=True, inline="always")
def pair_deceleration(alpha, gravity, literal, metric, fraction, disturbance_bound):
    """beta_i of (B3) in the coordinates z = Lambda^-1 x of ``metric``, m/s^2.

    A_i = min_k a_ik sqrt(m_k) over the axes the metric weighs is the radius of the
    largest ball of z-accelerations inside the image of follower i's box (it can
    accelerate at A_i along any direction of z); beta_i = f A_i - Delta_bar max_k sqrt(m_k)
    is what the barrier may count on once the disturbance took its worst share. Not
    positive: the design cannot brake (the scenario refuses it).
    """
    authority = np.inf
    weight = 0.0
    for k in range(3):
        if metric[k] > 0.0:
            reach = axis_authority(alpha, gravity, literal, k) * np.sqrt(metric[k])
            authority = min(authority, reach)
            weight = max(weight, np.sqrt(metric[k]))
    return fraction * authority - disturbance_bound * weight


@nb.njit(cache=True, inline="always")
def wall_deceleration(normal, alpha, gravity, literal, fraction, disturbance_bound):
    """beta of (B3) against the wall with unit normal n: f sum_k a_k |n_k| - Delta_bar
    (the box's reach along n, exactly: n is fixed)."""
    authority = 0.0
    for k in range(3):
        authority += axis_authority(alpha, gravity, literal, k) * abs(normal[k])
    return fraction * authority - disturbance_bound


@nb.njit(cache=True, inline="always")
def downwash_coordinates(x_i, v_i, x_j, v_j, metric):
    """(z, z_dot) = (Lambda^-1 (x_i - x_j), Lambda^-1 (v_i - v_j)) as six numbers (m, m/s):
    the pair in the coordinates where the downwash ellipsoid is a ball."""
    return (
        np.sqrt(metric[0]) * (x_i[0] - x_j[0]),
        np.sqrt(metric[1]) * (x_i[1] - x_j[1]),
        np.sqrt(metric[2]) * (x_i[2] - x_j[2]),
        np.sqrt(metric[0]) * (v_i[0] - v_j[0]),
        np.sqrt(metric[1]) * (v_i[1] - v_j[1]),
        np.sqrt(metric[2]) * (v_i[2] - v_j[2]),
    )


@nb.njit(cache=True, inline="always")
def braking_row(
    x_i, v_i, x_j, v_j, drag_i, drag_j, metric, safe_distance, beta_i, beta_j, gain,
    disturbance_term, delta_hat_i, row,
):  # fmt: skip
    """Follower i's share of the braking-barrier row for the pair (i, j), (B1)-(B4).

    With z = Lambda^-1 x_ij, d = ||z||, n = z / d, c = Lambda^-1 n and
    s = sqrt(2 beta (d - D_s)), beta = beta_i + beta_j, condition (B2) reads

        -c . (y_i - y_j) <= b0 - c . (Delta_i - Delta_j),
        b0 = kappa (s + d_dot) + beta d_dot / s + (||z_dot||^2 - d_dot^2) / d
             + c . (rho_i v_i - rho_j v_j),

    and follower i takes -c . y_i <= (beta_i / beta) b0 - ||c|| Delta_bar + c . Delta_hat_i
    (B4): its share of b0 and its own disturbance (the neighbour covers its own). A
    point at rest (an obstacle) is a neighbour with beta_j = 0 and no disturbance.

    Parameters
    ----------
    x_i, v_i, x_j, v_j : (3,) positions (m) and velocities (m/s)
    drag_i, drag_j : (3,) rho of each
    metric : (3,) diag (Lambda^-1)^2; safe_distance : D_s, m
    beta_i, beta_j : braking decelerations (B3), m/s^2
    gain : kappa of (B2), 1/s
    disturbance_term : Delta_bar, or zeta_1 with the own estimate ``delta_hat_i``
    row : (4,) receives the unit normal (3) and the right-hand side

    Returns
    -------
    float
        ||c||; 0 when the two coincide (the row is then 0 <= rhs).
    """
    z0, z1, z2, w0, w1, w2 = downwash_coordinates(x_i, v_i, x_j, v_j, metric)
    d = np.sqrt(z0 * z0 + z1 * z1 + z2 * z2)
    if d == 0.0:
        row[0], row[1], row[2], row[3] = 0.0, 0.0, 0.0, 0.0
        return 0.0
    n0, n1, n2 = z0 / d, z1 / d, z2 / d
    d_dot = n0 * w0 + n1 * w1 + n2 * w2
    tangential = (w0 * w0 + w1 * w1 + w2 * w2 - d_dot * d_dot) / d
    beta = beta_i + beta_j
    s = np.sqrt(2.0 * beta * max(d - safe_distance, MIN_GAP))
    # A = -c, the row's normal on y_i.
    a0, a1, a2 = -np.sqrt(metric[0]) * n0, -np.sqrt(metric[1]) * n1, -np.sqrt(metric[2]) * n2
    drag_diff = (
        a0 * (drag_i[0] * v_i[0] - drag_j[0] * v_j[0])
        + a1 * (drag_i[1] * v_i[1] - drag_j[1] * v_j[1])
        + a2 * (drag_i[2] * v_i[2] - drag_j[2] * v_j[2])
    )
    b0 = gain * (s + d_dot) + beta * d_dot / s + tangential - drag_diff
    norm = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    rhs = (beta_i / beta) * b0 - norm * disturbance_term
    rhs -= a0 * delta_hat_i[0] + a1 * delta_hat_i[1] + a2 * delta_hat_i[2]
    if norm > 0.0:
        row[0], row[1], row[2], row[3] = a0 / norm, a1 / norm, a2 / norm, rhs / norm
    else:  # the metric weighs no axis of z: nothing to impose
        row[0], row[1], row[2], row[3] = 0.0, 0.0, 0.0, 0.0
    return norm


@nb.njit(cache=True, inline="always")
def braking_wall_row(normal, offset, x, v, drag, beta, gain, disturbance_term, delta_hat, row):
    """The braking row for the wall n . x <= c (c already holds the ellipsoid), (B5).

    h0 = c - n . x, h0_dot = -n . v, s = sqrt(2 beta h0):

        n . (y + Delta_hat) <= kappa (s + h0_dot) + beta h0_dot / s - n . rho v - term

    ``beta`` is this wall's (the authority along n is sum_k a_k |n_k|, B3).
    """
    h0 = offset - (normal[0] * x[0] + normal[1] * x[1] + normal[2] * x[2])
    h0_dot = -(normal[0] * v[0] + normal[1] * v[1] + normal[2] * v[2])
    s = np.sqrt(2.0 * beta * max(h0, MIN_GAP))
    drag_term = normal[0] * drag[0] * v[0] + normal[1] * drag[1] * v[1] + normal[2] * drag[2] * v[2]
    own = normal[0] * delta_hat[0] + normal[1] * delta_hat[1] + normal[2] * delta_hat[2]
    for k in range(3):
        row[k] = normal[k]
    row[3] = gain * (s + h0_dot) + beta * h0_dot / s - drag_term - disturbance_term - own


@nb.njit(cache=True, inline="always")
def braking_barrier(x_i, v_i, x_j, v_j, metric, safe_distance, beta):
    """h_B of (B1) for a pair or a point (beta the pair's, or the follower's alone), m/s;
    -inf inside (d < D_s)."""
    d2 = 0.0
    dd = 0.0
    for k in range(3):
        dx = x_i[k] - x_j[k]
        d2 += metric[k] * dx * dx
        dd += metric[k] * dx * (v_i[k] - v_j[k])
    d = np.sqrt(d2)
    if d < safe_distance:
        return -np.inf
    d_dot = dd / d if d > 0.0 else 0.0
    return np.sqrt(2.0 * beta * (d - safe_distance)) + d_dot


@nb.njit(cache=True, inline="always")
def braking_static_row(b, x, v, d, term, delta_hat, zeros, point, pv, row):
    """Follower's braking row for static barrier b (a wall, B5, or an obstacle, B6), on
    the acceleration a = u + g_bar, into ``row``; ``d`` is its FollowerDesign. An
    obstacle is the pair row against its closest point (moving with the tangential part
    of v beside a segment, as in :func:`safehull.control.barriers.closest_point`) with
    the follower's deceleration alone."""
    literal = d.input_form == LITERAL
    if int(b[0]) == WALL:
        beta = wall_deceleration(b[1:4], d.alpha, d.gravity, literal, d.braking_fraction,
                                 d.disturbance_bound)  # fmt: skip
        # (B7): the wall moved in by the buffer.
        braking_wall_row(b[1:4], b[4] - d.braking_buffer, x, v, d.drag, beta, d.braking_gain,
                         term, delta_hat, row)  # fmt: skip
        return
    closest_point(b, x, v, point, pv)
    metric = b[8:11]
    beta = pair_deceleration(d.alpha, d.gravity, literal, metric, d.braking_fraction,
                             d.disturbance_bound)  # fmt: skip
    braking_row(x, v, point, pv, d.drag, zeros, metric, b[7] + d.braking_buffer, beta, 0.0,
                d.braking_gain, term, delta_hat, row)  # fmt: skip


@nb.njit(cache=True, forceinline=False)
def static_braking_barrier(b, x, v, alpha, gravity, literal, fraction, disturbance_bound,
                           point, pv):  # fmt: skip
    """h_B (B1) of follower (x, v) against static barrier b, m/s (-inf inside): the
    safe-start test of the braking method."""
    if int(b[0]) == WALL:
        beta = wall_deceleration(b[1:4], alpha, gravity, literal, fraction, disturbance_bound)
        h0 = b[4] - (b[1] * x[0] + b[2] * x[1] + b[3] * x[2])
        if h0 < 0.0:
            return -np.inf
        return np.sqrt(2.0 * beta * h0) - (b[1] * v[0] + b[2] * v[1] + b[3] * v[2])
    closest_point(b, x, v, point, pv)
    metric = b[8:11]
    beta = pair_deceleration(alpha, gravity, literal, metric, fraction, disturbance_bound)
    return braking_barrier(x, v, point, pv, metric, b[7], beta)


@nb.njit(cache=True, forceinline=False)
def pair_braking_barriers(x, v, pair_i, pair_j, alpha, gravity, literal, metric,
                          safe_distance, fraction, disturbance_bound, out):  # fmt: skip
    """h_B (B1) of the listed follower pairs into ``out`` (the safe-start test)."""
    for p in range(pair_i.shape[0]):
        i, j = pair_i[p], pair_j[p]
        beta = pair_deceleration(alpha[i], gravity, literal, metric, fraction,
                                 disturbance_bound) + pair_deceleration(
            alpha[j], gravity, literal, metric, fraction, disturbance_bound)  # fmt: skip
        out[p] = braking_barrier(x[i], v[i], x[j], v[j], metric, safe_distance, beta)
