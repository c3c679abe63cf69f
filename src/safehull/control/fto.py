"""Distributed fixed-time observer of the desired velocity (23)-(24).

Follower i estimates v_id = d/dt x_id from its neighbours' estimates only (Remark 3.1:
a leader's estimate is its velocity q_j). The paper's sgn term chatters in discrete
time (erratum 9); two chattering-free discretizations are offered.
"""

from __future__ import annotations

import numba as nb
import numpy as np

SGN = 0
BOUNDARY_LAYER = 1
IMPLICIT = 2
FTO_MODES = {"sgn": SGN, "boundary_layer": BOUNDARY_LAYER, "implicit": IMPLICIT}
TINY = 1e-200


@nb.njit(cache=True, inline="always")
def sig(value, exponent):
    """sig^a(c) = |c|^a sgn(c) (Sec. 2.1)."""
    return np.abs(value) ** exponent * np.sign(value)


@nb.njit(cache=True, inline="always")
def synchronization_error(
    own_vhat, neighbour_vhat, neighbour_weight, n_neighbours, leader_q, leader_weight,
    n_leaders, out,
):  # fmt: skip
    """e_i of (23): sum_j a_ij (v_hat_id - v_hat_jd), with v_hat_jd = q_j for leaders.

    Parameters
    ----------
    own_vhat : (3,) follower i's own estimate v_hat_id, m/s
    neighbour_vhat : (K, 3) its follower neighbours' broadcast estimates (first
        ``n_neighbours`` rows), m/s; neighbour_weight : (K,) their a_ij
    leader_q : (L, 3) velocities of the leaders it hears (first ``n_leaders`` rows), m/s;
        leader_weight : (L,) their a_ij
    out : (3,) receives e_i
    """
    for k in range(3):
        acc = 0.0
        for j in range(n_neighbours):
            acc += neighbour_weight[j] * (own_vhat[k] - neighbour_vhat[j, k])
        for j in range(n_leaders):
            acc += leader_weight[j] * (own_vhat[k] - leader_q[j, k])
        out[k] = acc


@nb.njit(cache=True, inline="always")
def fto_rate(e, degree, k1, k2, exponent, mode, boundary, dt, out):
    """d v_hat_id / dt of (24) for one sample, per axis.

    Parameters
    ----------
    e : (3,) synchronization error e_i of (23)
    degree : float, in-degree d_i = sum_j a_ij
    k1, k2, exponent : gains of (24) (k2 > r_bar, exponent a > 1)
    mode : SGN (the paper), BOUNDARY_LAYER (sgn -> sat(e/boundary)) or IMPLICIT
        IMPLICIT evaluates the set-valued sgn at the end of the step with the neighbours
        held (Acary-Brogliato): with c = e - d_i dt k1 sig^a(e), the sign becomes
        sat(c / (d_i k2 dt)); it reaches e = 0 exactly instead of chattering around it.
    boundary : float, layer width phi for BOUNDARY_LAYER, m/s
    dt : float, control period, s
    out : (3,) receives the rate, m/s^2
    """
    for k in range(3):
        # The chattering-free modes drive e geometrically to zero; below 1e-200 (no physical
        # meaning) it is flushed so that the loop never computes with subnormal floats,
        # which cost about a hundred times a normal operation.
        ek = e[k] if abs(e[k]) > TINY else 0.0
        smooth = -k1 * sig(ek, exponent)
        if mode == SGN:
            switch = np.sign(ek)
        elif mode == BOUNDARY_LAYER:
            switch = min(1.0, max(-1.0, ek / boundary))
        else:
            predicted = ek + degree * dt * smooth
            switch = min(1.0, max(-1.0, predicted / (degree * k2 * dt)))
        out[k] = smooth - k2 * switch
