"""The team tick: every follower's law on one snapshot of the broadcast bus.

:func:`team_tick` is what a central computer (the simulator, a ground station) runs once
per control period: for each follower it delivers that follower's messages from the
bus through the neighbour lists (:func:`hear`), takes its own design
(:func:`follower_design`) and calls :func:`~safehull.control.follower.follower_law`. It
evaluates no leader script (the caller passes the leaders' p, q) and counts nothing: the
per-follower outcomes come back in a :class:`TeamReport` for whoever records them.

The team's design is held as per-follower arrays (:class:`TeamDesign`) with the graph as
compressed neighbour lists (CSR: follower i's links are ``ptr[i]:ptr[i + 1]``), so a tick
costs the links it has, not N^2.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from safehull.control.central import central_pair_row
from safehull.control.ecbf import ACCELERATION, ESTIMATE, barrier
from safehull.control.follower import FollowerDesign, compiled_follower_law
from safehull.control.messages import LEADERS, NEIGHBOURS, SENSED
from safehull.control.qp import RELAXED
from safehull.control.rows import static_rows

#: The FollowerDesign fields that differ per follower: the team holds them as arrays
#: with one row per follower (the others are shared).
PER_FOLLOWER = ("drag", "alpha", "degree", "eso_omega", "eso_phi", "eso_gamma")

#: Every follower's design: the fields of :class:`FollowerDesign` (those in PER_FOLLOWER as
#: per-follower arrays: drag (N, 3), alpha (N,), degree (N,), eso_omega (N, 3), eso_phi
#: (N, 3, 3, 3), eso_gamma (N, 3, 3, 2)), then the graph as CSR lists: neighbour_ptr
#: (N + 1,), neighbour_index (E,) 0-based followers ascending, neighbour_weight (E,); the
#: same for leader links (0-based leader indices).
TeamDesign = NamedTuple(
    "TeamDesign",
    [
        *FollowerDesign.__annotations__.items(),
        *((name, np.ndarray) for name in ("neighbour_ptr", "neighbour_index", "neighbour_weight",
                                          "leader_ptr", "leader_index", "leader_weight")),
    ],
)  # fmt: skip
TeamDesign.__module__ = __name__


class TeamReport(NamedTuple):
    """Each follower's outcome of the last tick (N,): see follower_law's Returns."""

    status: np.ndarray  # int64: OPTIMAL, RELAXED or FAILED
    modified: np.ndarray  # bool
    slack: np.ndarray  # float, m/s^2
    rows: np.ndarray  # int64
    fallback: np.ndarray  # bool
    finite: np.ndarray  # bool: the command is finite


def make_report(n: int) -> TeamReport:
    return TeamReport(
        status=np.zeros(n, dtype=np.int64),
        modified=np.zeros(n, dtype=np.bool_),
        slack=np.zeros(n),
        rows=np.zeros(n, dtype=np.int64),
        fallback=np.zeros(n, dtype=np.bool_),
        finite=np.ones(n, dtype=np.bool_),
    )


def compressed_rows(weights) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSR lists (ptr, index, weight) of the non-zero entries of each row, ascending
    (``weights`` dense or a scipy sparse array)."""
    from scipy import sparse

    rows = sparse.csr_array(weights, dtype=float)
    rows.sum_duplicates()
    rows.eliminate_zeros()
    rows.sort_indices()
    return (rows.indptr.astype(np.int64), rows.indices.astype(np.int64),
            np.ascontiguousarray(rows.data, dtype=float))  # fmt: skip


def all_others(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Sensing candidates when every follower may sense every other: CSR (ptr, index)."""
    ptr = np.arange(n + 1, dtype=np.int64) * max(n - 1, 0)
    index = np.array([j for i in range(n) for j in range(n) if j != i], dtype=np.int64)
    return ptr, index


def team_design(
    adjacency, n_followers: int, *, eso_phi: np.ndarray, eso_gamma: np.ndarray,
    **shared,
) -> TeamDesign:  # fmt: skip
    """A :class:`TeamDesign` from the graph's adjacency (N, N + M) (rows: followers;
    columns: followers, then leaders), the ESO's cached discretization and the remaining
    fields by name (per-follower arrays and shared constants of TeamDesign)."""
    from scipy import sparse

    adjacency = sparse.csr_array(adjacency, dtype=float)
    n = n_followers
    nb_ptr, nb_index, nb_weight = compressed_rows(adjacency[:n, :n])
    ld_ptr, ld_index, ld_weight = compressed_rows(adjacency[:n, n:])
    return TeamDesign(
        eso_phi=np.ascontiguousarray(eso_phi),
        eso_gamma=np.ascontiguousarray(eso_gamma),
        degree=np.asarray(adjacency[:n].sum(axis=1), dtype=float).ravel(),
        neighbour_ptr=nb_ptr,
        neighbour_index=nb_index,
        neighbour_weight=nb_weight,
        leader_ptr=ld_ptr,
        leader_index=ld_index,
        leader_weight=ld_weight,
        **shared,
    )


@nb.njit(cache=True, inline="always")
def follower_design(team, i):
    """Follower i's own :class:`FollowerDesign`, a view into the team's arrays (the fields
    in the order of FollowerDesign; a test checks it against the names)."""
    return FollowerDesign(
        team.gravity, team.drag[i], team.alpha[i], team.degree[i], team.eso_omega[i],
        team.eso_dt, team.eso_phi[i], team.eso_gamma[i], team.fto_k1, team.fto_k2,
        team.fto_exponent, team.fto_mode, team.fto_boundary, team.k3, team.k4,
        team.safety_enabled, team.safe_distance, team.metric, team.gain_h, team.gain_hdot,
        team.input_form, team.margin_mode, team.disturbance_bound, team.eso_error_bound,
        team.eso_settle_time, team.sensing_radius, team.barriers, team.method,
        team.braking_fraction, team.braking_gain, team.braking_buffer, team.deadlock_resolve,
        team.deadlock_speed, team.deadlock_push, team.deadlock_after, team.deadlock_turn,
        team.deadlock_hold, team.stale_rows, team.apf_gain, team.apf_range,
    )  # fmt: skip


@nb.njit(cache=True, inline="always")
def hear(i, team, bus_x, bus_v, bus_vhat, bus_age, leader_p, leader_q, sensed_ptr, sensed_index,
         heard):  # fmt: skip
    """Deliver follower i's messages of this tick from the bus into ``heard``.

    Parameters
    ----------
    bus_x, bus_v, bus_vhat : (N, 3) what every follower broadcast this tick (or, on a bus
        of what follower i holds, the last message of each)
    bus_age : (N,) how old each row's message is, s (zeros: all sent this tick)
    leader_p, leader_q : (M, 3) the leaders' broadcast positions and velocities
    sensed_ptr, sensed_index : CSR candidates each follower senses (for safety rows)
    """
    h = heard
    c = 0
    for e in range(team.neighbour_ptr[i], team.neighbour_ptr[i + 1]):
        j = team.neighbour_index[e]
        h.neighbour_weight[c] = team.neighbour_weight[e]
        for k in range(3):
            h.neighbour_x[c, k] = bus_x[j, k]
            h.neighbour_v[c, k] = bus_v[j, k]
            h.neighbour_vhat[c, k] = bus_vhat[j, k]
        c += 1
    h.counts[NEIGHBOURS] = c
    c = 0
    for e in range(team.leader_ptr[i], team.leader_ptr[i + 1]):
        j = team.leader_index[e]
        h.leader_weight[c] = team.leader_weight[e]
        for k in range(3):
            h.leader_p[c, k] = leader_p[j, k]
            h.leader_q[c, k] = leader_q[j, k]
        c += 1
    h.counts[LEADERS] = c
    c = 0
    for e in range(sensed_ptr[i], sensed_ptr[i + 1]):
        j = sensed_index[e]
        h.sensed_alpha[c] = team.alpha[j]
        h.sensed_age[c] = bus_age[j]
        for k in range(3):
            h.sensed_x[c, k] = bus_x[j, k]
            h.sensed_v[c, k] = bus_v[j, k]
            h.sensed_drag[c, k] = team.drag[j, k]
        c += 1
    h.counts[SENSED] = c


@nb.njit(cache=True, forceinline=False)
def follower_tick(
    i, t, dt, team, bus_x, bus_v, bus_vhat, bus_age, leader_p, leader_q, sensed_ptr,
    sensed_index, eso_i, vhat_i, escape_i, jammed_i, active_set_i, heard, scratch, u_i,
    u_nominal_i,
):  # fmt: skip
    """Follower i's law on its bus for one tick: its messages from the bus (its inbox,
    :func:`hear`), then the law (:func:`~safehull.control.follower.compiled_follower_law`).
    The per-follower tick outside the simulator: :func:`team_tick` runs it for every
    follower on one snapshot, a follower on its own computer on what it last heard from
    each other follower (rows j != i). The simulator's loop makes the same two steps
    inlined (safehull.sim.loop.control_period), on a bus of what follower i holds.

    Returns follower_law's (status, modified, slack, rows, fallback).
    """
    hear(i, team, bus_x, bus_v, bus_vhat, bus_age, leader_p, leader_q, sensed_ptr, sensed_index,
         heard)  # fmt: skip
    return compiled_follower_law(
        t, dt, follower_design(team, i), bus_x[i], bus_v[i], heard, eso_i, vhat_i, escape_i,
        jammed_i, active_set_i, scratch, u_i, u_nominal_i,
    )  # fmt: skip


@nb.njit(cache=True, inline="always")
def record_outcome(report, i, outcome, u_i):
    """Follower i's outcome of :func:`follower_tick` into the TeamReport; returns whether
    its command u_i is finite."""
    status, modified, slack, rows, fallback = outcome
    finite = np.isfinite(u_i[0]) and np.isfinite(u_i[1]) and np.isfinite(u_i[2])
    report.status[i] = status
    report.modified[i] = modified
    report.slack[i] = slack
    report.rows[i] = rows
    report.fallback[i] = fallback
    report.finite[i] = finite
    return finite


@nb.njit(cache=True, inline="always")
def team_tick(
    t, dt, team, bus_x, bus_v, bus_vhat, bus_age, leader_p, leader_q, sensed_ptr, sensed_index,
    eso, vhat, escape, active_sets, heard, scratch, u, u_nominal, report,
):  # fmt: skip
    """Every follower's law for one tick on one snapshot of the bus.

    Every follower reads the same snapshot, so the order in which they are computed does
    not matter. Compiled without reference counting: nothing here allocates.

    Parameters
    ----------
    t, dt : time of the sample and length of the tick, s
    team : TeamDesign
    bus_x, bus_v, bus_vhat : (N, 3) the broadcast snapshot (row i: follower i's own
        measurement and estimate)
    bus_age : (N,) each row's age, s (zeros for a snapshot taken now)
    leader_p, leader_q : (M, 3) the leaders now
    sensed_ptr, sensed_index : CSR sensing candidates (:func:`all_others` for all pairs)
    eso : (N, 3, 3), vhat : (N, 3) the followers' observer states, advanced in place
    escape : (N, ESCAPE_WIDTH) their deadlock states (control.deadlock), advanced in place
    active_sets : (N, ACTIVE_SET_WIDTH) int64 their QPs' last active sets
        (control.qp_warm), updated in place
    heard : Heard, scratch : FollowerScratch (reused for each follower)
    u, u_nominal : (N, 3) receive the commands
    report : TeamReport, receives each follower's outcome

    Returns
    -------
    int : the number of followers whose command is not finite
    """
    bad = 0
    for i in range(bus_x.shape[0]):
        outcome = follower_tick(i, t, dt, team, bus_x, bus_v, bus_vhat, bus_age, leader_p,
                                leader_q, sensed_ptr, sensed_index, eso[i], vhat[i], escape[i],
                                report.status[i] == RELAXED, active_sets[i], heard, scratch,
                                u[i], u_nominal[i])  # fmt: skip
        if not record_outcome(report, i, outcome, u[i]):
            bad += 1
    return bad


class TeamRows(NamedTuple):
    """One period's team QP (C1)-(C2) of control.central, as :func:`team_rows` fills it."""

    pair: np.ndarray  # (P, 2) int64: followers i < j of each pair row
    pair_rows: np.ndarray  # (P, 4): unit normal on y_i - y_j, right-hand side
    owner: np.ndarray  # (S,) int64: the follower of each wall / obstacle row
    static_rows: np.ndarray  # (S, 4): unit normal on y_owner, right-hand side
    counts: np.ndarray  # (3,) int64: pair rows, static rows filled; pairs past capacity
    nominal: np.ndarray  # (N, 3): each follower's y0 (its law's nominal, the box's variable)
    bound: np.ndarray  # (N,): alpha_i, the box |y_ik| <= alpha_i


def make_team_rows(n: int, pair_capacity: int, n_barriers: int) -> TeamRows:
    """Empty :class:`TeamRows` for n followers, at most ``pair_capacity`` pair rows (the
    sensing candidates' count bounds it) and every follower's ``n_barriers`` rows."""
    pairs = max(1, pair_capacity)
    statics = max(1, n * n_barriers)
    return TeamRows(
        pair=np.zeros((pairs, 2), dtype=np.int64),
        pair_rows=np.zeros((pairs, 4)),
        owner=np.zeros(statics, dtype=np.int64),
        static_rows=np.zeros((statics, 4)),
        counts=np.zeros(3, dtype=np.int64),
        nominal=np.zeros((n, 3)),
        bound=np.zeros(n),
    )


@nb.njit(cache=True, forceinline=False)
def team_rows(t, team, x, v, eso, sensed_ptr, sensed_index, scratch, rows):
    """The safety rows (C2) of the team QP for the sample at t, from the broadcast x, v
    (N, 3) and the followers' ESO states (N, 3, 3) before this tick's update: each pair of
    sensing candidates once (i < j; the lists are symmetric), its right-hand side +inf
    (no row) while the two are outside the sensing radius, so that the QP's pattern
    changes only with the candidate lists; then each follower's wall and obstacle rows
    (control.barriers, as its own QP's). Fills ``rows`` but for the nominal commands (the
    followers' laws give them)."""
    d = team
    shift = d.input_form == ACCELERATION
    use_estimate = d.margin_mode == ESTIMATE and t >= d.eso_settle_time
    term = d.eso_error_bound if use_estimate else d.disturbance_bound
    radius2 = d.sensing_radius * d.sensing_radius
    difference = scratch.vec[10]
    own_hat = scratch.vec[2]
    p = 0
    dropped = 0
    for i in range(x.shape[0]):
        rows.bound[i] = d.alpha[i]
        for e in range(sensed_ptr[i], sensed_ptr[i + 1]):
            j = sensed_index[e]
            if j <= i:
                continue
            if p >= rows.pair.shape[0]:
                dropped += 1
                continue
            for k in range(3):
                difference[k] = eso[i, k, 2] - eso[j, k, 2] if use_estimate else 0.0
            central_pair_row(x[i], v[i], x[j], v[j], d.drag[i], d.drag[j], d.metric,
                             d.safe_distance, d.gain_h, d.gain_hdot, term, term, difference,
                             rows.pair_rows[p])  # fmt: skip
            if barrier(x[i], x[j], d.metric, 0.0) > radius2:
                rows.pair_rows[p, 3] = np.inf
            rows.pair[p, 0], rows.pair[p, 1] = i, j
            p += 1
    s = 0
    if d.barriers.shape[0] > 0:
        for i in range(x.shape[0]):
            for k in range(3):
                own_hat[k] = eso[i, k, 2] if use_estimate else 0.0
            m = static_rows(follower_design(d, i), x[i], v[i], term, own_hat, shift, scratch, 0)
            for r in range(m):
                rows.owner[s] = i
                for k in range(3):
                    rows.static_rows[s, k] = scratch.normals[r, k]
                rows.static_rows[s, 3] = scratch.rhs[r]
                s += 1
    rows.counts[0], rows.counts[1], rows.counts[2] = p, s, dropped
