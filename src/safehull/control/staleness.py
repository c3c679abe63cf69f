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

What this does not cover: measurement noise (``comms.position_noise_m``), a plant whose
acceleration leaves the box (the rigid body's attitude lag), and the braking method's rows
(they use the advanced message, without a margin).
"""

from __future__ import annotations

import numba as nb
import numpy as np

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


@nb.njit(cache=True)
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
