"""What the simulation records: the loop's counters, in-loop safety metrics, and the
decimated log.

The recorder reads the plant's true state and the team tick's :class:`TeamReport`; the
controllers never see it. Counter slots are in :mod:`safehull.sim.counters`.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from safehull.control.barriers import SEGMENT, static_margin
from safehull.control.ecbf import ACCELERATION, barrier, margin_of_barrier
from safehull.control.qp import FAILED, RELAXED
from safehull.sim.counters import (
    C_COLLISION_STEPS,
    C_FIRST_COLLISION_T,
    C_FIRST_OBSTACLE_BREACH_T,
    C_FIRST_WALL_BREACH_T,
    C_FOLLOWER_TICKS,
    C_MAX_INPUT_VIOLATION,
    C_MAX_ROWS,
    C_MAX_SLACK,
    C_MIN_BODY_Z,
    C_MIN_MARGIN,
    C_MIN_MARGIN_PAIR,
    C_MIN_MARGIN_T,
    C_MIN_OBSTACLE,
    C_MIN_OBSTACLE_WHO,
    C_MIN_WALL,
    C_MIN_WALL_WHO,
    C_NONFINITE_T,
    C_QP_FAILED,
    C_QP_FALLBACK,
    C_QP_INFEASIBLE,
    C_QP_MODIFIED,
    N_COUNTERS,
)
from safehull.sim.infeasibility import make_event_table


class Recorder(NamedTuple):
    """Counters of a run (N followers)."""

    counters: np.ndarray  # (N_COUNTERS,)
    qp_modified: np.ndarray  # (N,) int64 periods with the command modified
    qp_infeasible: np.ndarray  # (N,) int64 infeasible periods
    nearest: np.ndarray  # (N,) scratch: each follower's smallest h (48) this step
    min_h: np.ndarray  # (1,) the smallest h (48) of the run so far (inf before the first)
    events: np.ndarray  # (E, EVENT_WIDTH) infeasible periods (sim.infeasibility)
    events_recorded: np.ndarray  # (1,) int64 rows of ``events`` in use
    open_event: np.ndarray  # (N,) int64 each follower's open period's row (-1: none)
    in_period: np.ndarray  # (N,) bool each follower's last tick was infeasible


class SimLog(NamedTuple):
    """Decimated time series (T samples, N followers)."""

    t: np.ndarray  # (T,)
    x: np.ndarray  # (T, N, 3)
    v: np.ndarray
    u: np.ndarray
    u_nominal: np.ndarray
    delta_hat: np.ndarray
    vhat: np.ndarray
    pair_margin: np.ndarray  # (T, N) ||Lambda^-1 x_ij|| - D_s to the nearest follower j, m
    nearest_follower: np.ndarray  # (T, N) int64 that j (0-based; -1: alone)
    modified: np.ndarray  # (T, N) bool
    infeasible: np.ndarray  # (T, N) bool
    R: np.ndarray  # (T, N, 3, 3)
    thrust: np.ndarray  # (T, N)
    wall_margin: np.ndarray  # (T, N) each follower's clearance to its nearest wall, m
    obstacle_margin: np.ndarray  # (T, N) ... to its nearest obstacle, m (inf: none)


def make_recorder(n: int) -> Recorder:
    counters = np.zeros(N_COUNTERS)
    counters[C_MIN_MARGIN] = np.inf
    counters[C_MIN_MARGIN_PAIR] = -1.0
    counters[C_FIRST_COLLISION_T] = -1.0
    counters[C_NONFINITE_T] = -1.0
    counters[C_MIN_BODY_Z] = 1.0
    counters[C_MIN_WALL] = counters[C_MIN_OBSTACLE] = np.inf
    counters[C_MIN_WALL_WHO] = counters[C_MIN_OBSTACLE_WHO] = -1.0
    counters[C_FIRST_WALL_BREACH_T] = counters[C_FIRST_OBSTACLE_BREACH_T] = -1.0
    return Recorder(
        counters=counters,
        qp_modified=np.zeros(n, dtype=np.int64),
        qp_infeasible=np.zeros(n, dtype=np.int64),
        nearest=np.zeros(n),
        min_h=np.full(1, np.inf),
        **make_event_table(n),
    )


def empty_log(n_samples: int, n: int) -> SimLog:
    shape = (n_samples, n, 3)
    return SimLog(
        t=np.zeros(n_samples),
        x=np.zeros(shape),
        v=np.zeros(shape),
        u=np.zeros(shape),
        u_nominal=np.zeros(shape),
        delta_hat=np.zeros(shape),
        vhat=np.zeros(shape),
        pair_margin=np.full((n_samples, n), np.inf),
        nearest_follower=np.full((n_samples, n), -1, dtype=np.int64),
        modified=np.zeros((n_samples, n), dtype=np.bool_),
        infeasible=np.zeros((n_samples, n), dtype=np.bool_),
        R=np.zeros((n_samples, n, 3, 3)),
        thrust=np.zeros((n_samples, n)),
        wall_margin=np.full((n_samples, n), np.inf),
        obstacle_margin=np.full((n_samples, n), np.inf),
    )


def truncate_log(log: SimLog, kept: int) -> SimLog:
    return SimLog(*(arr[:kept] for arr in log))


def clear_log(log: SimLog) -> None:
    """Back to :func:`empty_log`'s values, for the next chunk of a streamed log: the rows
    a sample fills only in part (nearest pair, wall and obstacle margins) start empty."""
    log.pair_margin.fill(np.inf)
    log.nearest_follower.fill(-1)
    log.wall_margin.fill(np.inf)
    log.obstacle_margin.fill(np.inf)


@nb.njit(cache=True, inline="always")
def record_tick(t, team, report, u, rec):
    """Count one team tick's outcomes (the :class:`TeamReport`) and input violations;
    returns False if a command is not finite."""
    c = rec.counters
    shift = team.input_form == ACCELERATION
    worst_violation = 0.0
    finite = True
    for i in range(report.status.shape[0]):
        if not report.finite[i]:
            c[C_NONFINITE_T] = t
            finite = False
        c[C_FOLLOWER_TICKS] += 1
        if report.modified[i]:
            c[C_QP_MODIFIED] += 1
            rec.qp_modified[i] += 1
        status = report.status[i]
        if status == RELAXED:
            c[C_QP_INFEASIBLE] += 1
            rec.qp_infeasible[i] += 1
        elif status == FAILED:
            c[C_QP_FAILED] += 1
            rec.qp_infeasible[i] += 1
        if report.fallback[i]:
            c[C_QP_FALLBACK] += 1
        c[C_MAX_SLACK] = max(c[C_MAX_SLACK], report.slack[i])
        c[C_MAX_ROWS] = max(c[C_MAX_ROWS], report.rows[i])
        for d in range(3):
            a = u[i, d] + (team.gravity[d] if shift else 0.0)
            worst_violation = max(worst_violation, abs(a) - team.alpha[i])
    c[C_MAX_INPUT_VIOLATION] = max(c[C_MAX_INPUT_VIOLATION], worst_violation)
    return finite


@nb.njit(cache=True, forceinline=False)
def barrier_metrics(t, barriers, x, rec, log, logged, row, point, point_velocity):
    """Clearances at time t to walls and obstacles (control.barriers): the smallest
    of each kind with when and who in the counters, each follower's nearest in log row ``row``.

    Not inlined: in the loop of a run without barriers its code would cost ~20 % of the
    loop's time (measured) even though it never runs.
    """
    c = rec.counters
    for i in range(x.shape[0]):
        nearest_wall = nearest_obstacle = np.inf
        for b in range(barriers.shape[0]):
            margin = static_margin(barriers[b], x[i], point, point_velocity)
            wall = int(barriers[b, 0]) <= SEGMENT
            slot = C_MIN_WALL if wall else C_MIN_OBSTACLE
            if margin < c[slot]:
                c[slot] = margin
                c[slot + 1] = t
                c[slot + 2] = i * barriers.shape[0] + b
            first = C_FIRST_WALL_BREACH_T if wall else C_FIRST_OBSTACLE_BREACH_T
            if margin < 0.0 and c[first] < 0.0:
                c[first] = t
            if wall:
                nearest_wall = min(nearest_wall, margin)
            else:
                nearest_obstacle = min(nearest_obstacle, margin)
        if logged:
            log.wall_margin[row, i] = nearest_wall
            log.obstacle_margin[row, i] = nearest_obstacle


@nb.njit(cache=True, inline="always")
def pair_metrics(t, x, metric, safe_distance, rec, log, logged, row, ptr, index, listed):
    """The follower pairs' barrier (48) at time t: the smallest margin with when and
    who (pair i < j as i * N + j), collisions, and in log row ``row`` (when ``logged``)
    each follower's margin to its nearest follower. h is compared; the margin
    (:func:`~safehull.control.ecbf.margin_of_barrier`) only for the log and new minima.

    Every pair, or with ``listed`` the pairs in the CSR sensing lists (ptr, index: lists
    symmetric and ascending, as sensing.grid_candidates makes them), visited in the same
    order (i, then j > i ascending), so a radius covering every pair gives the same record.
    A pair not listed was farther than the sensing radius at the last control period (with
    the radius rule of neighbours.py it cannot reach D_s before the next); its nearest-follower
    entry in the log is then inf / -1.
    """
    n = x.shape[0]
    c = rec.counters
    ds = safe_distance
    best_h = rec.min_h[0]
    collided = False
    s = row
    if logged:
        for i in range(n):
            rec.nearest[i] = np.inf
    for i in range(n):
        if listed:
            first, last = ptr[i], ptr[i + 1]
        else:
            first, last = i + 1, n
        for e in range(first, last):
            j = index[e] if listed else e
            if j <= i:
                continue
            h = barrier(x[i], x[j], metric, ds)
            if h < best_h:
                best_h = h
                rec.min_h[0] = h
                c[C_MIN_MARGIN] = margin_of_barrier(h, ds)
                c[C_MIN_MARGIN_T] = t
                c[C_MIN_MARGIN_PAIR] = i * n + j
            if h < 0.0:
                collided = True
            if logged:
                if h < rec.nearest[i]:
                    rec.nearest[i] = h
                    log.nearest_follower[s, i] = j
                if h < rec.nearest[j]:
                    rec.nearest[j] = h
                    log.nearest_follower[s, j] = i
    if collided:
        c[C_COLLISION_STEPS] += 1
        if c[C_FIRST_COLLISION_T] < 0.0:
            c[C_FIRST_COLLISION_T] = t
    if logged:
        for i in range(n):
            if rec.nearest[i] < np.inf:
                log.pair_margin[s, i] = margin_of_barrier(rec.nearest[i], ds)


@nb.njit(cache=True, inline="always")
def log_sample(s, t, plant, ctrl, log):
    """Sample s of the log: the true state, the commands, the observers' estimates."""
    log.t[s] = t
    log_rows(s, plant, ctrl, log, 0, plant.x.shape[0])


@nb.njit(cache=True, inline="always")
def log_rows(s, plant, ctrl, log, first, last):
    """Followers first <= i < last of log sample s (all of :func:`log_sample` but t)."""
    report = ctrl.report
    for i in range(first, last):
        log.modified[s, i] = report.modified[i]
        log.infeasible[s, i] = report.status[i] != 0
        for d in range(3):
            log.x[s, i, d] = plant.x[i, d]
            log.v[s, i, d] = plant.v[i, d]
            log.u[s, i, d] = ctrl.u[i, d]
            log.u_nominal[s, i, d] = ctrl.u_nominal[i, d]
            log.delta_hat[s, i, d] = ctrl.eso[i, d, 2]
            log.vhat[s, i, d] = ctrl.vhat[i, d]
            for e in range(3):
                log.R[s, i, d, e] = plant.R[i, d, e]
        log.thrust[s, i] = ctrl.thrust[i]


@nb.njit(cache=True, inline="always")
def pair_metrics_rows(first, last, x, metric, safe_distance, rec, log, logged, row, ptr, index,
                      listed, part):  # fmt: skip
    """:func:`pair_metrics` for followers first <= i < last (a thread's block, sim.crew).

    Into ``part`` (3,): the block's smallest h over its pairs i < j, the first in pair
    order (h, i * N + j), and 1.0 if one of them collided; with ``logged``, each of its
    followers' nearest follower over all its pairs into log row ``row`` and rec.nearest,
    visited in ascending j as :func:`pair_metrics` visits them (h is symmetric in i, j to
    the bit). :func:`merge_pair_parts` then makes pair_metrics' record, bit for bit.
    """
    n = x.shape[0]
    best_h, best_pair, collided = np.inf, -1, False
    for i in range(first, last):
        if listed:
            begin, end = ptr[i], ptr[i + 1]
        else:
            begin, end = 0, n
        near_h, near_j = np.inf, -1
        for e in range(begin, end):
            j = index[e] if listed else e
            if j == i or (j < i and not logged):
                continue
            h = barrier(x[i], x[j], metric, safe_distance)
            if j > i:
                if h < best_h:
                    best_h, best_pair = h, i * n + j
                if h < 0.0:
                    collided = True
            if logged and h < near_h:
                near_h, near_j = h, j
        if logged:
            rec.nearest[i] = near_h
            if near_j >= 0:
                log.nearest_follower[row, i] = near_j
                log.pair_margin[row, i] = margin_of_barrier(near_h, safe_distance)
    part[0], part[1], part[2] = best_h, best_pair, 1.0 if collided else 0.0


@nb.njit(cache=True, inline="always")
def merge_pair_parts(t, parts, safe_distance, rec):
    """The blocks' parts of :func:`pair_metrics_rows` (T, 3), in block order, into the
    record: the smallest margin with when and who, the collisions."""
    c = rec.counters
    collided = False
    for w in range(parts.shape[0]):
        h = parts[w, 0]
        if h < rec.min_h[0]:
            rec.min_h[0] = h
            c[C_MIN_MARGIN] = margin_of_barrier(h, safe_distance)
            c[C_MIN_MARGIN_T] = t
            c[C_MIN_MARGIN_PAIR] = parts[w, 1]
        if parts[w, 2] > 0.0:
            collided = True
    if collided:
        c[C_COLLISION_STEPS] += 1
        if c[C_FIRST_COLLISION_T] < 0.0:
            c[C_FIRST_COLLISION_T] = t
