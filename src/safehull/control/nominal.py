"""Backstepping nominal controller (35)-(41) with errata 1-2."""

from __future__ import annotations

import numba as nb


@nb.njit(cache=True, inline="always")
def nominal_command(
    own_x,
    own_v,
    neighbour_x,
    neighbour_v,
    neighbour_weight,
    n_neighbours,
    leader_p,
    leader_q,
    leader_weight,
    n_leaders,
    vhat_d,
    vhat_d_rate,
    delta_hat,
    drag,
    gravity,
    k3,
    k4,
    out,
):
    """Nominal input u_bar_i of (41).

    z2_i = sum_j a_ij (x_i - x_j)                          (35), x_j = p_j for leaders
    v*_i = -k3 z2_i + v_hat_id                             (39), erratum 1
    z3_i = v_i - v*_i                                      (40)
    dv*_i/dt = -k3 sum_j a_ij (v_i - v_j) + dv_hat_id/dt   erratum 2: no acceleration used
    u_bar_i = -g_bar - rho_i v_i - Delta_hat_i - z2_i - k4 z3_i + dv*_i/dt     (41)

    Parameters
    ----------
    own_x, own_v : (3,) follower i's own measured position (m) and velocity (m/s)
    neighbour_x, neighbour_v : (K, 3) its follower neighbours' broadcast positions and
        velocities (first ``n_neighbours`` rows); neighbour_weight : (K,) their a_ij
    leader_p, leader_q : (L, 3) positions and velocities of the leaders it hears (first
        ``n_leaders`` rows); leader_weight : (L,) their a_ij
    vhat_d : (3,) own FTO estimate, m/s; vhat_d_rate : (3,) its rate (24) this sample
    delta_hat : (3,) own ESO disturbance estimate, m/s^2
    drag : (3,) rho_i; gravity : (3,) g_bar
    k3, k4 : gains of (39), (41)
    out : (3,) receives u_bar_i, m/s^2
    """
    for k in range(3):
        z2 = 0.0
        z2_rate = 0.0
        for j in range(n_neighbours):
            a = neighbour_weight[j]
            z2 += a * (own_x[k] - neighbour_x[j, k])
            z2_rate += a * (own_v[k] - neighbour_v[j, k])
        for j in range(n_leaders):
            a = leader_weight[j]
            z2 += a * (own_x[k] - leader_p[j, k])
            z2_rate += a * (own_v[k] - leader_q[j, k])
        v_star = -k3 * z2 + vhat_d[k]
        z3 = own_v[k] - v_star
        v_star_rate = -k3 * z2_rate + vhat_d_rate[k]
        out[k] = -gravity[k] - drag[k] * own_v[k] - delta_hat[k] - z2 - k4 * z3 + v_star_rate
