"""Safety rows on stale messages (docs/safety-methods.md, "Stale messages").

A follower's row for a sensed neighbour j reads j's last message, sent ``age`` seconds ago
(delay, jitter, losses). ``comms.stale_rows`` chooses what the rows do with it: take it as
received (the default), advance it (1), or advance it and lower the ECBF row by the margin
(1 and 2, for the paper's ECBF row (56)-(60)):

1. **The message advanced by its age**: the row uses x_j + age v_j and v_j (constant
   velocity over the age), not the position j had when it spoke.
2. **A margin for what the age can hide.** Over the age, j's acceleration is bounded:
   ``|x_j''| <= A_j = sqrt(3) alpha_j (+ g in the literal form) + Delta_bar + rho_j,max V``
   with ``V = |v_j| + (sqrt(3) alpha_j (+ g) + Delta_bar) age`` the largest speed it can
   reach (drag only slows a vehicle: ``d|v|/dt <= |a + Delta|``). So the prediction is off
   by at most ``e_x = A_j age^2 / 2`` in position and ``e_v = A_j age`` in velocity. Every
   term of the row's right-hand side is a polynomial in the relative state; expanding it
   about the prediction bounds its change by the errors exactly (:func:`stale_pair_margin`),
   and the row's normal -2 Lambda^-2 x_ij moves by at most 2 m_max e_x, which the
   follower's own command (inside its box) and its own estimate Delta_hat turn into a
   further bound. Follower i subtracts its share of the first and all of the second from
   its row: if each follower of the pair meets its own robust row, the pair's true
   condition (59) holds, whatever each one's messages' ages (each bounds its own view's
   error), so Lemma 2.5's argument goes through with the true states.

The braking method's rows (B4) get a margin of their own, (B8)
(:func:`stale_braking_margin`): each term of b0 bounded from below over the same error
ball, since the braking barrier's slope is unbounded at its boundary.

What this does not cover: measurement noise (``comms.position_noise_m``) and a plant whose
acceleration leaves the box (the rigid body's attitude lag).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from safehull.control.braking import MIN_GAP, downwash_coordinates

#: comms.stale_rows: the rows on the message as received, advanced by its age, or advanced
#: and lowered by the margin.
AS_RECEIVED, ADVANCED, ROBUST = 0, 1, 2
STALE_ROWS = {"as_received": AS_RECEIVED, "advanced": ADVANCED, "robust": ROBUST}


@nb.njit(cache=True, inline="always")
def advance_message(x_j, v_j, age, out):
    """x_j + age v_j: the neighbour's position now if it kept its velocity (m)."""
    for k in range(3):
        out[k] = x_j[k] + age * v_j[k]


@nb.njit(cache=True, inline="always")
def _norm(a0, a1, a2):
    return np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)


@nb.njit(cache=True, inline="always")
def message_error_bounds(alpha_j, drag_j, v_j, age, disturbance_bound, gravity_norm):
    """(e_x, e_v): how far j's true position (m) and velocity (m/s) can be from its message
    advanced by ``age`` (s). ``gravity_norm`` is g in the literal input form (the box is on
    u, the acceleration is u + g_bar), 0 in the acceleration form."""
    push = np.sqrt(3.0) * alpha_j + gravity_norm + disturbance_bound
    speed = _norm(v_j[0], v_j[1], v_j[2]) + push * age
    accel = push + max(drag_j[0], drag_j[1], drag_j[2]) * speed
    return 0.5 * accel * age * age, accel * age


@nb.njit(cache=True, forceinline=False)
def stale_pair_margin(x_i, v_i, x_j, v_j, drag_i, drag_j, metric, gain_h, gain_hdot, share,
                      disturbance_term, own_hat, alpha_i, e_x, e_v):  # fmt: skip
    """How much follower i lowers its ECBF row's right-hand side (the unnormalized one of
    :func:`safehull.control.ecbf.ecbf_row`, m^2/s^2 units of A_ij y_i <= rhs) for a message
    of j known only to e_x (m), e_v (m/s).

    ``x_j``, ``v_j`` are the advanced message; the others as in ecbf_row (alpha_i bounds
    i's command: |y_i| <= sqrt(3) alpha_i in the box). With M = Lambda^-2 (m_max its
    largest entry), x = x_i - x_j, v = v_i - v_j, w = rho_i v_i - rho_j v_j, the errors of
    h, h_dot, 2 v'Mv, the drag term and ||A_ij|| are bounded by

        2|Mx| e_x + m e_x^2,   2(|Mv| e_x + |Mx| e_v + m e_x e_v),   4|Mv| e_v + 2 m e_v^2,
        2(|Mw| e_x + rho_j |Mx| e_v + m rho_j e_x e_v),   2 m e_x,

    and the normal's error 2 m e_x by 2 m e_x (sqrt(3) alpha_i + |Delta_hat_i|).
    """
    m = max(metric[0], metric[1], metric[2])
    rho_j = max(drag_j[0], drag_j[1], drag_j[2])
    x0, x1, x2 = x_i[0] - x_j[0], x_i[1] - x_j[1], x_i[2] - x_j[2]
    v0, v1, v2 = v_i[0] - v_j[0], v_i[1] - v_j[1], v_i[2] - v_j[2]
    mx = _norm(metric[0] * x0, metric[1] * x1, metric[2] * x2)
    mv = _norm(metric[0] * v0, metric[1] * v1, metric[2] * v2)
    mw = _norm(metric[0] * (drag_i[0] * v_i[0] - drag_j[0] * v_j[0]),
               metric[1] * (drag_i[1] * v_i[1] - drag_j[1] * v_j[1]),
               metric[2] * (drag_i[2] * v_i[2] - drag_j[2] * v_j[2]))  # fmt: skip
    h_err = 2.0 * mx * e_x + m * e_x * e_x
    hdot_err = 2.0 * (mv * e_x + mx * e_v + m * e_x * e_v)
    curvature_err = 4.0 * mv * e_v + 2.0 * m * e_v * e_v
    drag_err = 2.0 * (mw * e_x + rho_j * mx * e_v + m * rho_j * e_x * e_v)
    normal_err = 2.0 * m * e_x
    b_err = gain_h * h_err + gain_hdot * hdot_err + curvature_err + drag_err
    own = np.sqrt(3.0) * alpha_i + _norm(own_hat[0], own_hat[1], own_hat[2])
    return share * (b_err + 2.0 * normal_err * disturbance_term) + normal_err * own


@nb.njit(cache=True, forceinline=False)
def stale_braking_margin(x_i, v_i, x_j, v_j, drag_i, drag_j, metric, safe_distance, beta_i,
                         beta_j, gain, disturbance_term, own_hat, alpha_i, e_x, e_v):  # fmt: skip
    """How much follower i lowers its braking row's right-hand side (the unnormalized one
    of :func:`safehull.control.braking.braking_row`, -c . y_i <= rhs) for a message of j
    known only to e_x (m), e_v (m/s): (B8) of docs/safety-methods.md.

    ``x_j``, ``v_j`` are the advanced message, the others as in braking_row (alpha_i bounds
    i's command: |y_i| <= sqrt(3) alpha_i in the box). In z = Lambda^-1 x the errors are at
    most E_x = sqrt(m) e_x and E_v = sqrt(m) e_v (m the largest entry of the metric), so
    the true d lies in [d - E_x, d + E_x], the direction n moves by at most
    dn = min(2, 2 E_x / d), the closing speed by dd = dn (|z_dot| + E_v) + E_v, and each
    term of b0 (B4) has a lower bound over that ball, taken term by term:

        kappa (s- + d_dot - dd),  beta (d_dot - dd) / s+ or / s- (its sign decides),
        (|z_dot_perp| - dd - E_v - |d_dot| dn)+^2 / (d + E_x),
        c . p - sqrt(m) dn (|p| + rho_j e_v) - |c| rho_j e_v      (p = rho_i v_i - rho_j v_j)

    with s+- = sqrt(2 beta (d +- E_x - D_s)). Where the ball reaches D_s its lower side is
    the braking row's own floor (``MIN_GAP``): the row then asks for what a pair at the
    boundary closing at dd would need, and the QP relaxes it when the box cannot give it.
    The normal -c moves by at most sqrt(m) dn, which i's command and its own estimate
    turn into sqrt(m) dn (term + |Delta_hat_i| + sqrt(3) alpha_i). Returns i's share
    beta_i / beta of the b0 error plus that; 0 for a fresh message.
    """
    if e_x == 0.0 and e_v == 0.0:
        return 0.0
    root = np.sqrt(max(metric[0], metric[1], metric[2]))
    big_x, big_v = root * e_x, root * e_v
    z0, z1, z2, w0, w1, w2 = downwash_coordinates(x_i, v_i, x_j, v_j, metric)
    d = _norm(z0, z1, z2)
    if d == 0.0:
        return 0.0  # braking_row imposes nothing on coinciding points either
    n0, n1, n2 = z0 / d, z1 / d, z2 / d
    speed = _norm(w0, w1, w2)
    d_dot = n0 * w0 + n1 * w1 + n2 * w2
    perp = _norm(w0 - d_dot * n0, w1 - d_dot * n1, w2 - d_dot * n2)
    beta = beta_i + beta_j
    s_hat = np.sqrt(2.0 * beta * max(d - safe_distance, MIN_GAP))
    s_low = np.sqrt(2.0 * beta * max(d - big_x - safe_distance, MIN_GAP))
    s_high = np.sqrt(2.0 * beta * max(d + big_x - safe_distance, MIN_GAP))
    dn = min(2.0, 2.0 * big_x / d)
    dd = dn * (speed + big_v) + big_v
    slow = d_dot - dd
    # b0's terms as braking_row has them, and their lower bounds over the ball.
    predicted = gain * (s_hat + d_dot) + beta * d_dot / s_hat + perp * perp / d
    lowest = gain * (s_low + slow) + beta * slow / (s_high if slow >= 0.0 else s_low)
    perp_low = max(0.0, perp - dd - big_v - abs(d_dot) * dn)
    lowest += perp_low * perp_low / (d + big_x)
    rho_j = max(drag_j[0], drag_j[1], drag_j[2])
    p0 = drag_i[0] * v_i[0] - drag_j[0] * v_j[0]
    p1 = drag_i[1] * v_i[1] - drag_j[1] * v_j[1]
    p2 = drag_i[2] * v_i[2] - drag_j[2] * v_j[2]
    c_norm = _norm(np.sqrt(metric[0]) * n0, np.sqrt(metric[1]) * n1, np.sqrt(metric[2]) * n2)
    drag_err = root * dn * (_norm(p0, p1, p2) + rho_j * e_v) + c_norm * rho_j * e_v
    b0_err = max(predicted - lowest, 0.0) + drag_err
    own = disturbance_term + _norm(own_hat[0], own_hat[1], own_hat[2]) + np.sqrt(3.0) * alpha_i
    return (beta_i / beta) * b0_err + root * dn * own
