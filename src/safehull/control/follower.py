"""One follower's whole control law for one control period.

:func:`follower_step` is what runs on follower i (or, for real vehicles, what a ground
station calls once per tick for follower i). It reads only

- its own measurement (row i of the broadcast bus) and its own observer states,
- the broadcast messages (x_j, v_j, v_hat_jd) of its graph neighbours,
- the broadcast positions and velocities of the followers it senses (safety rows),
- p_j, q_j of the leaders it listens to,

and team-wide design constants (graph weights, gains, rho_j and alpha_j). It never reads
global truth: no leader acceleration, no other follower's x_d, no true Delta.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from .barriers import static_row
from .ecbf import ACCELERATION, ESTIMATE, barrier, ecbf_row
from .eso import eso_update
from .fto import fto_rate, synchronization_error
from .nominal import nominal_command
from .qp import FAILED, OPTIMAL, RELAXED, make_workspace, solve_safety_qp

__all__ = [
    "ControllerParams",
    "FollowerScratch",
    "follower_step",
    "make_scratch",
    "OPTIMAL",
    "RELAXED",
    "FAILED",
]


class ControllerParams(NamedTuple):
    """Design constants of the team's controllers (units SI; shapes N followers, M leaders).

    adjacency_ff (N, N), adjacency_fl (N, M), degree (N,): graph weights a_ij and d_i.
    drag (N, 3): rho_i, known to the controllers. gravity (3,): g_bar.
    eso_phi (N, 3, 3, 3), eso_gamma (N, 3, 3, 2): discretized ESO (17).
    fto_*: gains k1, k2, a of (24), discretization mode and boundary layer width.
    k3, k4: nominal gains (39), (41).
    safety_enabled: apply the ECBF-QP filter (62); else u = u_bar (Case 1).
    safe_distance: D_s; metric (3,): diag (Lambda^-1)^2; gain_h, gain_hdot: K of (51).
    alpha (N,): input bounds; input_form: ACCELERATION (a = u + g_bar) or LITERAL (u).
    margin_mode: WORST_CASE or ESTIMATE (erratum 6); disturbance_bound: Delta_bar;
    eso_error_bound: zeta_1; eso_settle_time: T_1.
    sensing_radius: followers farther than this (in ||Lambda^-1 x_ij||) get no row.
    dt: control period, s.
    barriers (K, STATIC_WIDTH): walls and obstacles (control.barriers), one row each.
    """

    adjacency_ff: np.ndarray
    adjacency_fl: np.ndarray
    degree: np.ndarray
    drag: np.ndarray
    gravity: np.ndarray
    eso_phi: np.ndarray
    eso_gamma: np.ndarray
    fto_k1: float
    fto_k2: float
    fto_exponent: float
    fto_mode: int
    fto_boundary: float
    k3: float
    k4: float
    safety_enabled: bool
    safe_distance: float
    metric: np.ndarray
    gain_h: float
    gain_hdot: float
    alpha: np.ndarray
    input_form: int
    margin_mode: int
    disturbance_bound: float
    eso_error_bound: float
    eso_settle_time: float
    sensing_radius: float
    dt: float
    barriers: np.ndarray


class FollowerScratch(NamedTuple):
    """Preallocated work arrays of one follower step (reused every period)."""

    vec: np.ndarray  # (10, 3): e, rate, delta_hat, y0, y, lo, hi, w, barrier point, its rate
    rows: np.ndarray  # (max_rows, 4): ECBF rows [normal, rhs]
    normals: np.ndarray  # (max_rows, 3)
    rhs: np.ndarray  # (max_rows,)
    zeros: np.ndarray  # (3,)
    qp: tuple  # QPWorkspace


def make_scratch(max_rows: int) -> FollowerScratch:
    """Scratch for a follower with at most ``max_rows`` safety rows (sensed neighbours,
    walls and obstacles)."""
    rows = max(1, max_rows)
    return FollowerScratch(
        vec=np.zeros((10, 3)),
        rows=np.zeros((rows, 4)),
        normals=np.zeros((rows, 3)),
        rhs=np.zeros(rows),
        zeros=np.zeros(3),
        qp=make_workspace(rows),
    )


@nb.njit(cache=True)
def static_rows(i, params, x_bus, v_bus, term, own_hat, shift, scratch, m):
    """Follower i's rows for the walls and obstacles, appended after row m; returns the
    new row count. Not inlined: a run without barriers would pay for its code (~20 %)."""
    p = params
    point, point_velocity = scratch.vec[8], scratch.vec[9]
    for b in range(p.barriers.shape[0]):
        static_row(
            p.barriers[b], x_bus[i], v_bus[i], p.drag[i], p.gain_h, p.gain_hdot, term,
            own_hat, scratch.zeros, point, point_velocity, scratch.rows[m],
        )  # fmt: skip
        # The row is on a = u + g_bar; the literal form's variable is u.
        lift = 0.0
        for k in range(3):
            scratch.normals[m, k] = scratch.rows[m, k]
            lift += scratch.rows[m, k] * p.gravity[k]
        scratch.rhs[m] = scratch.rows[m, 3] - (0.0 if shift else lift)
        m += 1
    return m


@nb.njit(cache=True, inline="always")
def follower_step(
    i,
    t,
    params,
    x_bus,
    v_bus,
    vhat_bus,
    leader_p,
    leader_q,
    eso_state,
    vhat,
    scratch,
    u_out,
    u_nominal_out,
):
    """Compute follower i's command for this period and advance its observers.

    Parameters
    ----------
    i : int, follower (0-based)
    t : float, time of this sample, s
    params : ControllerParams
    x_bus, v_bus : (N, 3) broadcast positions and velocities (row i: own measurement)
    vhat_bus : (N, 3) broadcast FTO estimates, taken at the start of this period
    leader_p, leader_q : (M, 3) leader positions and velocities now (only the rows of
        leaders follower i listens to are read)
    eso_state : (N, 3, 3) ESO states; row i is updated in place
    vhat : (N, 3) FTO estimates; row i is updated in place
    scratch : FollowerScratch
    u_out, u_nominal_out : (3,) receive u_i* (applied, m/s^2) and u_bar_i

    Returns
    -------
    status : int
        OPTIMAL, RELAXED (QP infeasible, minimal-violation command) or FAILED.
    modified : bool
        Whether the filter changed the nominal command.
    slack : float
        Largest safety-row violation accepted when RELAXED (m/s^2), else 0.
    rows : int
        Number of safety rows.
    fallback : bool
        The QP's fast path failed its certificate and the exact path gave the command.
    """
    p = params
    e, rate, delta_hat = scratch.vec[0], scratch.vec[1], scratch.vec[2]
    y0, y, lo, hi = scratch.vec[3], scratch.vec[4], scratch.vec[5], scratch.vec[6]
    w = scratch.vec[7]
    for k in range(3):
        delta_hat[k] = eso_state[i, k, 2]

    synchronization_error(i, vhat_bus, p.adjacency_ff, p.adjacency_fl, leader_q, e)
    fto_rate(
        e, p.degree[i], p.fto_k1, p.fto_k2, p.fto_exponent, p.fto_mode, p.fto_boundary, p.dt, rate
    )
    nominal_command(
        i,
        x_bus,
        v_bus,
        p.adjacency_ff,
        p.adjacency_fl,
        leader_p,
        leader_q,
        vhat[i],
        rate,
        delta_hat,
        p.drag[i],
        p.gravity,
        p.k3,
        p.k4,
        u_nominal_out,
    )

    status = OPTIMAL
    modified = False
    fallback = False
    slack = 0.0
    m = 0
    if p.safety_enabled:
        shift = p.input_form == ACCELERATION
        use_estimate = p.margin_mode == ESTIMATE and t >= p.eso_settle_time
        term = p.eso_error_bound if use_estimate else p.disturbance_bound
        own_hat = delta_hat if use_estimate else scratch.zeros
        n = x_bus.shape[0]
        for j in range(n):
            if j == i:
                continue
            # ||Lambda^-1 x_ij||^2: the barrier (48) with D_s = 0.
            if barrier(x_bus[i], x_bus[j], p.metric, 0.0) > p.sensing_radius * p.sensing_radius:
                continue
            share = p.alpha[i] / (p.alpha[i] + p.alpha[j])
            ecbf_row(
                x_bus[i],
                v_bus[i],
                x_bus[j],
                v_bus[j],
                p.drag[i],
                p.drag[j],
                p.metric,
                p.safe_distance,
                p.gain_h,
                p.gain_hdot,
                share,
                term,
                own_hat,
                scratch.rows[m],
            )
            for k in range(3):
                scratch.normals[m, k] = scratch.rows[m, k]
            scratch.rhs[m] = scratch.rows[m, 3]
            m += 1
        if p.barriers.shape[0] > 0:
            m = static_rows(i, p, x_bus, v_bus, term, own_hat, shift, scratch, m)
        for k in range(3):
            offset = p.gravity[k] if shift else 0.0
            y0[k] = u_nominal_out[k] + offset
            lo[k] = -p.alpha[i]
            hi[k] = p.alpha[i]
        status, slack, fallback = solve_safety_qp(
            scratch.normals, scratch.rhs, m, lo, hi, y0, y, scratch.qp
        )
        for k in range(3):
            offset = p.gravity[k] if shift else 0.0
            u_out[k] = y[k] - offset
            if abs(y[k] - y0[k]) > 1e-9 * (1.0 + abs(y0[k])):
                modified = True
    else:
        for k in range(3):
            u_out[k] = u_nominal_out[k]

    for k in range(3):
        vhat[i, k] += p.dt * rate[k]
        w[k] = u_out[k] + p.gravity[k] + p.drag[i, k] * v_bus[i, k]
    eso_update(eso_state[i], p.eso_phi[i], p.eso_gamma[i], x_bus[i], w)
    return status, modified, slack, m, fallback
