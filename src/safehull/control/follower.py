"""One follower's whole control law for one tick: what runs on follower i.

:func:`follower_law` reads only

- follower i's own design (:class:`FollowerDesign`: gains, rho_i, alpha_i, D_s, the ECBF
  poles, its observers' continuous-time parameters, the static walls and obstacles),
- its own measurement x_i, v_i and its own observer states (ESO, FTO),
- what it heard this tick (:class:`~safehull.control.messages.Heard`),
- the tick's actual period dt (the ESO's discretization follows it).

It never reads global truth: no leader acceleration, no other follower's x_d or observer
state, no true Delta, no team index. The same function runs in the simulator (through
:func:`safehull.control.team.team_tick`) and on a ground station or companion computer.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from safehull.control.barriers import static_row
from safehull.control.braking import BRAKING, braking_row, braking_static_row, pair_deceleration
from safehull.control.deadlock import turn_nominal, watch_stall
from safehull.control.ecbf import ACCELERATION, ESTIMATE, barrier, ecbf_row
from safehull.control.eso import eso_discretize, eso_update
from safehull.control.fto import fto_rate, synchronization_error
from safehull.control.messages import LEADERS, NEIGHBOURS, SENSED
from safehull.control.nominal import nominal_command
from safehull.control.qp import FAILED, OPTIMAL, RELAXED, solve_safety_qp
from safehull.control.qp_conflict import BOX_FACES
from safehull.control.qp_dual import make_workspace
from safehull.control.qp_priority import relax_pairs_first
from safehull.control.staleness import (
    AS_RECEIVED,
    ROBUST,
    advance_message,
    message_error_bounds,
    stale_pair_margin,
)

__all__ = [
    "FollowerDesign",
    "FollowerScratch",
    "follower_law",
    "compiled_follower_law",
    "make_scratch",
    "OPTIMAL",
    "RELAXED",
    "FAILED",
]


class FollowerDesign(NamedTuple):
    """One follower's design constants (units SI).

    gravity (3,): g_bar. drag (3,): rho_i. alpha: input bound alpha_i, m/s^2.
    degree: d_i = sum_j a_ij of its configured links.
    eso_omega (3,): ESO bandwidths (17), rad/s; eso_phi (3, 3, 3), eso_gamma (3, 3, 2):
    their discretization for the period eso_dt (s), cached: a tick of another length
    discretizes afresh.
    fto_*: gains k1, k2, a of (24), discretization mode and boundary layer width.
    k3, k4: nominal gains (39), (41).
    safety_enabled: apply the ECBF-QP filter (62); else u = u_bar (Case 1).
    safe_distance: D_s; metric (3,): diag (Lambda^-1)^2; gain_h, gain_hdot: K of (51).
    input_form: ACCELERATION (a = u + g_bar) or LITERAL (u).
    margin_mode: WORST_CASE or ESTIMATE (erratum 6); disturbance_bound: Delta_bar;
    eso_error_bound: zeta_1; eso_settle_time: T_1.
    sensing_radius: sensed followers farther than this (in ||Lambda^-1 x_ij||) get no row.
    barriers (K, STATIC_WIDTH): walls and obstacles (control.barriers), one row each.
    method: ECBF (the paper's rows (48)-(61)) or BRAKING (control.braking, (B1)-(B6));
    braking_fraction: f of (B3); braking_gain: kappa of (B2), 1/s.
    braking_buffer: delta of (B7), m: what the braking rows keep above D_s and the walls'
    and obstacles' surfaces.
    deadlock_*: control.deadlock's resolve flag, speed (m/s), push (m/s^2), after (s),
    turn (rad) and hold (s).
    stale_rows: AS_RECEIVED, ADVANCED or ROBUST (control.staleness) for a message that is
    not this tick's.
    """

    gravity: np.ndarray
    drag: np.ndarray
    alpha: float
    degree: float
    eso_omega: np.ndarray
    eso_dt: float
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
    input_form: int
    margin_mode: int
    disturbance_bound: float
    eso_error_bound: float
    eso_settle_time: float
    sensing_radius: float
    barriers: np.ndarray
    method: int
    braking_fraction: float
    braking_gain: float
    braking_buffer: float
    deadlock_resolve: bool
    deadlock_speed: float
    deadlock_push: float
    deadlock_after: float
    deadlock_turn: float
    deadlock_hold: float
    stale_rows: int


class FollowerScratch(NamedTuple):
    """Preallocated work arrays of one follower tick (reused every tick)."""

    vec: np.ndarray  # (11, 3): e, rate, delta_hat, y0, y, lo, hi, w, barrier point, its
    #                  rate, a stale message advanced by its age
    rows: np.ndarray  # (max_rows, 4): ECBF rows [normal, rhs]
    normals: np.ndarray  # (max_rows, 3)
    rhs: np.ndarray  # (max_rows,)
    zeros: np.ndarray  # (3,)
    eso_phi: np.ndarray  # (3, 3, 3): the ESO for a tick whose dt is not the cached one
    eso_gamma: np.ndarray  # (3, 3, 2)
    qp: tuple  # QPWorkspace
    source: np.ndarray  # (max_rows,) int64: each row's origin, sensed slot j >= 0 or -1 - b
    #                     for wall / obstacle b (who an infeasible period names)
    conflict: np.ndarray  # (max_rows + BOX_FACES,) bool: control.qp_conflict's subset


def make_scratch(max_rows: int) -> FollowerScratch:
    """Scratch for a follower with at most ``max_rows`` safety rows (sensed followers,
    walls and obstacles)."""
    rows = max(1, max_rows)
    return FollowerScratch(
        vec=np.zeros((11, 3)),
        rows=np.zeros((rows, 4)),
        normals=np.zeros((rows, 3)),
        rhs=np.zeros(rows),
        zeros=np.zeros(3),
        eso_phi=np.zeros((3, 3, 3)),
        eso_gamma=np.zeros((3, 3, 2)),
        qp=make_workspace(rows),
        source=np.zeros(rows, dtype=np.int64),
        conflict=np.zeros(rows + BOX_FACES, dtype=np.bool_),
    )


@nb.njit(cache=True, inline="always")
def _append_static_row(design, shift, scratch, m):
    """Row m from scratch.rows[m] (on a = u + g_bar) into the QP's normals and rhs, on the
    variable y of the input form (the literal form's variable is u)."""
    lift = 0.0
    for k in range(3):
        scratch.normals[m, k] = scratch.rows[m, k]
        lift += scratch.rows[m, k] * design.gravity[k]
    scratch.rhs[m] = scratch.rows[m, 3] - (0.0 if shift else lift)


@nb.njit(cache=True)
def static_rows(design, x, v, term, own_hat, shift, scratch, m):
    """The ECBF rows for the walls and obstacles, appended after row m; returns the new
    row count. Not inlined: a run without barriers would pay for its code (~20 %)."""
    d = design
    point, point_velocity = scratch.vec[8], scratch.vec[9]
    for b in range(d.barriers.shape[0]):
        static_row(
            d.barriers[b], x, v, d.drag, d.gain_h, d.gain_hdot, term, own_hat, scratch.zeros,
            point, point_velocity, scratch.rows[m],
        )  # fmt: skip
        _append_static_row(d, shift, scratch, m)
        scratch.source[m] = -1 - b
        m += 1
    return m


@nb.njit(cache=True)
def braking_static_rows(design, x, v, term, own_hat, shift, scratch, m):
    """The braking rows (B5)-(B6) for the walls and obstacles, as :func:`static_rows`."""
    d = design
    point, point_velocity = scratch.vec[8], scratch.vec[9]
    for b in range(d.barriers.shape[0]):
        braking_static_row(d.barriers[b], x, v, d, term, own_hat, scratch.zeros, point,
                           point_velocity, scratch.rows[m])  # fmt: skip
        _append_static_row(d, shift, scratch, m)
        scratch.source[m] = -1 - b
        m += 1
    return m


@nb.njit(cache=True)
def stale_ecbf_row(design, x, v, heard, j, share, term, own_hat, literal, scratch, m):
    """Row m: the ECBF row (56)-(60) for sensed follower j whose message is
    heard.sensed_age[j] > 0 old, on the message advanced by its age and (stale_rows ROBUST)
    lowered by the margin for what the age can hide (control.staleness); returns m + 1.
    Not inlined: fresh messages (every ideal link) never pay for its code."""
    d, h = design, heard
    age = h.sensed_age[j]
    x_j = scratch.vec[10]
    advance_message(h.sensed_x[j], h.sensed_v[j], age, x_j)
    g = np.sqrt(d.gravity[0] ** 2 + d.gravity[1] ** 2 + d.gravity[2] ** 2) if literal else 0.0
    e_x, e_v = message_error_bounds(h.sensed_alpha[j], h.sensed_drag[j], h.sensed_v[j], age,
                                    d.disturbance_bound, g)  # fmt: skip
    norm = ecbf_row(
        x, v, x_j, h.sensed_v[j], d.drag, h.sensed_drag[j], d.metric, d.safe_distance,
        d.gain_h, d.gain_hdot, share, term, own_hat, scratch.rows[m],
    )  # fmt: skip
    if d.stale_rows == ROBUST:
        margin = stale_pair_margin(
            x, v, x_j, h.sensed_v[j], d.drag, h.sensed_drag[j], d.metric, d.gain_h,
            d.gain_hdot, share, term, own_hat, d.alpha, e_x, e_v,
        )  # fmt: skip
        scratch.rows[m, 3] -= margin / norm if norm > 0.0 else margin
    for k in range(3):
        scratch.normals[m, k] = scratch.rows[m, k]
    scratch.rhs[m] = scratch.rows[m, 3]
    scratch.source[m] = j
    return m + 1


@nb.njit(cache=True)
def braking_pair_rows(design, x, v, heard, term, own_hat, literal, scratch, m):
    """The braking rows (B4) for the sensed followers within the sensing radius, from row
    m on; returns the new row count. Not inlined: the ECBF's loop stays as it was."""
    d = design
    h = heard
    radius2 = d.sensing_radius * d.sensing_radius
    beta_i = pair_deceleration(d.alpha, d.gravity, literal, d.metric, d.braking_fraction,
                               d.disturbance_bound)  # fmt: skip
    for j in range(h.counts[SENSED]):
        if barrier(x, h.sensed_x[j], d.metric, 0.0) > radius2:
            continue
        beta_j = pair_deceleration(h.sensed_alpha[j], d.gravity, literal, d.metric,
                                   d.braking_fraction, d.disturbance_bound)  # fmt: skip
        x_j = h.sensed_x[j]
        if h.sensed_age[j] > 0.0 and d.stale_rows != AS_RECEIVED:  # advanced, no margin
            x_j = scratch.vec[10]
            advance_message(h.sensed_x[j], h.sensed_v[j], h.sensed_age[j], x_j)
        braking_row(
            x, v, x_j, h.sensed_v[j], d.drag, h.sensed_drag[j], d.metric,
            d.safe_distance + d.braking_buffer, beta_i, beta_j, d.braking_gain, term, own_hat,
            scratch.rows[m],
        )  # fmt: skip
        for k in range(3):
            scratch.normals[m, k] = scratch.rows[m, k]
        scratch.rhs[m] = scratch.rows[m, 3]
        scratch.source[m] = j
        m += 1
    return m


@nb.njit(cache=True, inline="always")
def follower_law(t, dt, design, x, v, heard, eso, vhat, escape, jammed, scratch, u_out,
                 u_nominal_out):  # fmt: skip
    """Follower i's command for this tick; advances its own observers over the tick.

    Parameters
    ----------
    t : float, time of this sample, s (selects the ESO margin after T_1, erratum 6)
    dt : float, length of this tick (the time until the next command), s
    design : FollowerDesign
    x, v : (3,) own measured position (m) and velocity (m/s)
    heard : Heard, this tick's messages
    eso : (3, 3) own ESO state per axis [x_hat, v_hat, Delta_hat], updated in place
    vhat : (3,) own FTO estimate v_hat_id (m/s), updated in place
    escape : (ESCAPE_WIDTH,) own deadlock state (control.deadlock), updated in place
    jammed : bool, its last tick's QP was infeasible (status RELAXED): the QP starts with
        its minimal-violation LP (:func:`~safehull.control.qp.solve_safety_qp`)
    scratch : FollowerScratch
    u_out, u_nominal_out : (3,) receive u_i* (applied, m/s^2) and u_bar_i

    Returns
    -------
    status : int
        OPTIMAL, RELAXED (QP infeasible, minimal-violation command) or FAILED.
    modified : bool
        Whether the filter changed the nominal command.
    slack : float
        Largest safety-row violation accepted when RELAXED (m/s^2; only the pair rows' when
        the walls and obstacles could be kept, docs/safety-methods.md), else 0.
    rows : int
        Number of safety rows.
    fallback : bool
        The QP's fast path failed its certificate and the exact path gave the command.
    """
    d = design
    h = heard
    n_neighbours, n_leaders = h.counts[NEIGHBOURS], h.counts[LEADERS]
    e, rate, delta_hat = scratch.vec[0], scratch.vec[1], scratch.vec[2]
    y0, y, lo, hi = scratch.vec[3], scratch.vec[4], scratch.vec[5], scratch.vec[6]
    w = scratch.vec[7]
    for k in range(3):
        delta_hat[k] = eso[k, 2]

    synchronization_error(
        vhat, h.neighbour_vhat, h.neighbour_weight, n_neighbours, h.leader_q, h.leader_weight,
        n_leaders, e,
    )  # fmt: skip
    fto_rate(e, d.degree, d.fto_k1, d.fto_k2, d.fto_exponent, d.fto_mode, d.fto_boundary, dt, rate)
    nominal_command(
        x, v, h.neighbour_x, h.neighbour_v, h.neighbour_weight, n_neighbours, h.leader_p,
        h.leader_q, h.leader_weight, n_leaders, vhat, rate, delta_hat, d.drag, d.gravity, d.k3,
        d.k4, u_nominal_out,
    )  # fmt: skip

    status = OPTIMAL
    modified = False
    fallback = False
    slack = 0.0
    m = 0
    if d.safety_enabled:
        shift = d.input_form == ACCELERATION
        use_estimate = d.margin_mode == ESTIMATE and t >= d.eso_settle_time
        term = d.eso_error_bound if use_estimate else d.disturbance_bound
        own_hat = delta_hat if use_estimate else scratch.zeros
        radius2 = d.sensing_radius * d.sensing_radius
        if d.method == BRAKING:
            m = braking_pair_rows(d, x, v, h, term, own_hat, not shift, scratch, m)
        else:
            for j in range(h.counts[SENSED]):
                # ||Lambda^-1 x_ij||^2: the barrier (48) with D_s = 0.
                if barrier(x, h.sensed_x[j], d.metric, 0.0) > radius2:
                    continue
                share = d.alpha / (d.alpha + h.sensed_alpha[j])
                if h.sensed_age[j] > 0.0 and d.stale_rows != AS_RECEIVED:
                    m = stale_ecbf_row(d, x, v, h, j, share, term, own_hat, not shift, scratch, m)
                    continue
                ecbf_row(
                    x, v, h.sensed_x[j], h.sensed_v[j], d.drag, h.sensed_drag[j], d.metric,
                    d.safe_distance, d.gain_h, d.gain_hdot, share, term, own_hat,
                    scratch.rows[m],
                )  # fmt: skip
                for k in range(3):
                    scratch.normals[m, k] = scratch.rows[m, k]
                scratch.rhs[m] = scratch.rows[m, 3]
                scratch.source[m] = j
                m += 1
        first_static = m
        if d.barriers.shape[0] > 0:
            if d.method == BRAKING:
                m = braking_static_rows(d, x, v, term, own_hat, shift, scratch, m)
            else:
                m = static_rows(d, x, v, term, own_hat, shift, scratch, m)
        for k in range(3):
            offset = d.gravity[k] if shift else 0.0
            y0[k] = u_nominal_out[k] + offset
            lo[k] = -d.alpha
            hi[k] = d.alpha
        turn_nominal(d, escape, y0, not shift)
        status, slack, fallback = solve_safety_qp(
            scratch.normals, scratch.rhs, m, lo, hi, y0, y, scratch.qp, jammed
        )
        if status == RELAXED and 0 < first_static < m:
            # Pair rows are given up before walls and obstacles (docs/safety-methods.md).
            kept, pair_slack = relax_pairs_first(scratch.normals, scratch.rhs, m, first_static,
                                                 lo, hi, y0, y, scratch.qp)  # fmt: skip
            if kept:
                slack = pair_slack
        watch_stall(d, escape, v, y0, y, not shift, dt)
        for k in range(3):
            offset = d.gravity[k] if shift else 0.0
            u_out[k] = y[k] - offset
            if abs(y[k] - y0[k]) > 1e-9 * (1.0 + abs(y0[k])):
                modified = True
    else:
        for k in range(3):
            u_out[k] = u_nominal_out[k]

    for k in range(3):
        vhat[k] += dt * rate[k]
        w[k] = u_out[k] + d.gravity[k] + d.drag[k] * v[k]
    if dt == d.eso_dt:
        eso_update(eso, d.eso_phi, d.eso_gamma, x, w)
    else:  # a tick of another length (a real station's clock): discretize afresh
        eso_discretize(d.eso_omega, dt, scratch.eso_phi, scratch.eso_gamma)
        eso_update(eso, scratch.eso_phi, scratch.eso_gamma, x, w)
    return status, modified, slack, m, fallback


@nb.njit(cache=True)
def compiled_follower_law(t, dt, design, x, v, heard, eso, vhat, escape, jammed, scratch,
                          u_out, u_nominal_out):  # fmt: skip
    """:func:`follower_law` as one compiled function of its own: what every caller outside
    the simulator's loop runs (a station's tick, a follower on its own computer, a test).

    Inlined, the law is compiled once more into every caller (about 45 s each, measured);
    called, its machine code is made once and shared by them all. The simulator's loop
    inlines :func:`follower_law` itself: there a call would pass ~50 arrays per follower
    per period (measured 1.6x slower for the loop's own period function).
    """
    return follower_law(t, dt, design, x, v, heard, eso, vhat, escape, jammed, scratch, u_out,
                        u_nominal_out)  # fmt: skip
