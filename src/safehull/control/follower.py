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

from safehull.control.apf import APF, apf_push
from safehull.control.braking import BRAKING
from safehull.control.bvc import BVC
from safehull.control.central import CENTRAL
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
from safehull.control.rows import (
    append_pair_row,
    braking_pair_rows,
    braking_static_rows,
    bvc_pair_rows,
    stale_ecbf_row,
    static_rows,
)
from safehull.control.staleness import AS_RECEIVED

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
    method: ECBF (the paper's rows (48)-(61), also the HOCBF's), BRAKING (control.braking,
    (B1)-(B8)), BVC (control.bvc: buffered Voronoi cells), APF (control.apf: potential
    fields, no QP) or CENTRAL (control.central: the team's QP filters the command; the
    law's own QP keeps only the box);
    braking_fraction: f of (B3); braking_gain: kappa of (B2), 1/s.
    braking_buffer: delta of (B7), m: what the braking rows keep above D_s and the walls'
    and obstacles' surfaces.
    deadlock_*: control.deadlock's resolve flag, speed (m/s), push (m/s^2), after (s),
    turn (rad) and hold (s).
    stale_rows: AS_RECEIVED, ADVANCED or ROBUST (control.staleness) for a message that is
    not this tick's.
    apf_gain: k of (APF1), m^4/s^2; apf_range: g0, the gap at which the field starts, m
    (method APF, control.apf).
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
    apf_gain: float
    apf_range: float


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


@nb.njit(cache=True, forceinline=True, _nrt=False)
def follower_law(t, dt, design, x, v, heard, eso, vhat, escape, jammed, active_set, scratch,
                 u_out, u_nominal_out):  # fmt: skip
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
    active_set : (ACTIVE_SET_WIDTH,) int64, own QP memory (control.qp_warm): the last
        period's active set, tried first; updated in place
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

    Compiled once (numba types and lowers it on its own, cached on disk) and inlined by
    LLVM into each caller (``forceinline``): the simulator's loop, the threads' blocks
    and :func:`compiled_follower_law` share its machine code instead of compiling it once
    each, without a call per follower (docs/design.md, decision 38). Without numba's
    reference counting (``_nrt=False``, as the loop): whichever caller compiles it first,
    it is the same code.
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
    m = np.int64(0)  # not a literal 0: see docs/design.md, decision 39
    if d.safety_enabled:
        shift = d.input_form == ACCELERATION
        use_estimate = d.margin_mode == ESTIMATE and t >= d.eso_settle_time
        term = d.eso_error_bound if use_estimate else d.disturbance_bound
        own_hat = delta_hat if use_estimate else scratch.zeros
        radius2 = d.sensing_radius * d.sensing_radius
        if d.method == BRAKING:
            m = braking_pair_rows(d, x, v, h, term, own_hat, not shift, scratch, m)
        elif d.method == BVC:
            m = bvc_pair_rows(d, x, v, h, term, own_hat, shift, scratch, m)
        elif d.method != APF and d.method != CENTRAL:  # the team's QP has the pair rows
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
                m = append_pair_row(scratch, m, j, 1.0, 0.0)
        first_static = m
        if d.barriers.shape[0] > 0 and d.method != APF and d.method != CENTRAL:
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
        if d.method == APF:  # (APF3): no QP, the pushes added and clipped to the box
            m = apf_push(d, x, v, h, scratch.vec[8], scratch.vec[9], y)
            for k in range(3):
                y[k] = min(max(y0[k] + y[k], lo[k]), hi[k])
        else:
            status, slack, fallback = solve_safety_qp(
                scratch.normals, scratch.rhs, m, lo, hi, y0, y, scratch.qp, jammed, active_set
            )
        if status == RELAXED and 0 < first_static < m:
            # Pair rows are given up before walls and obstacles (docs/safety-methods.md).
            kept, pair_slack = relax_pairs_first(scratch.normals, scratch.rhs, m, first_static,
                                                 lo, hi, y0, y, scratch.qp)  # fmt: skip
            if kept:
                slack = pair_slack
        if d.method != CENTRAL:  # the team's QP filters: watched where its answer is known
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


@nb.njit(cache=True, forceinline=False)
def compiled_follower_law(t, dt, design, x, v, heard, eso, vhat, escape, jammed, active_set,
                          scratch, u_out, u_nominal_out):  # fmt: skip
    """:func:`follower_law` as one compiled function of its own: what every caller outside
    the simulator's loop runs (a station's tick, a follower on its own computer, a test).

    Python and the station's compiled team tick call it; it inlines the law's one compiled
    copy (:func:`follower_law` is compiled on its own and inlined by LLVM), as the
    simulator's loop does, where a call would pass ~50 arrays per follower per period
    (measured 1.6x slower for the loop's own period function).
    """
    return follower_law(t, dt, design, x, v, heard, eso, vhat, escape, jammed, active_set,
                        scratch, u_out, u_nominal_out)  # fmt: skip
