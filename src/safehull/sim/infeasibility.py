"""Every infeasible period explained: the event table of a run (docs/safety-methods.md,
"Every infeasible period explained").

An *infeasible period* is a run of consecutive control ticks in which one follower's QP
(62) had no solution. When it begins, the follower's rows are still in the shared scratch
(:class:`~safehull.control.follower.FollowerScratch`); :func:`open_period` asks
:func:`~safehull.control.qp_conflict.conflicting_rows` which of them and which box faces
contradict each other, and records one event: when, who, the conflicting set (followers
by index, walls and obstacles by barrier index, box faces as a bit mask), and whether the
walls and obstacles alone could be kept (what :mod:`~safehull.control.qp_priority` then
did). While the period lasts, each tick extends it (its end, its tick count and its
largest slack); the period closes at the first feasible tick.

The explanation is the first tick's: the conflict may change while a period lasts (a
new neighbour arrives), which its largest slack and length still show. The table has a
fixed capacity; periods past it are counted (``C_EVENTS_DROPPED``), not lost silently.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from safehull.control.qp import RELAXED
from safehull.control.qp_conflict import (
    BOX_FACES,
    conflicting_rows,
    static_rows_feasible,
)
from safehull.sim.counters import (
    C_EVENTS_DROPPED,
    C_INFEASIBLE_PERIODS,
    CONFLICT_SLOTS,
    EV_BOX,
    EV_END,
    EV_FOLLOWER,
    EV_MAX_SLACK,
    EV_ROWS,
    EV_SIZE,
    EV_START,
    EV_STATIC_KEPT,
    EV_TICKS,
    EVENT_WIDTH,
)

#: Events a run records in detail (beyond it, counted only).
EVENT_CAPACITY = 4096


def make_event_table(n_followers: int, capacity: int = EVENT_CAPACITY) -> dict:
    """The recorder's event fields, empty: events (capacity, EVENT_WIDTH), events_recorded
    (1,) int64, open_event (N,) int64 (the row of each follower's open period, -1: none or
    not recorded), in_period (N,) bool."""
    return {
        "events": np.zeros((capacity, EVENT_WIDTH)),
        "events_recorded": np.zeros(1, dtype=np.int64),
        "open_event": np.full(n_followers, -1, dtype=np.int64),
        "in_period": np.zeros(n_followers, dtype=np.bool_),
    }


@nb.njit(cache=True, forceinline=False)
def describe_conflict(i, rows, scratch, sensed_ptr, sensed_index, ev):
    """Follower i's conflict, while its rows are in the scratch, into an event row's
    conflict columns (EV_STATIC_KEPT, EV_SIZE, EV_ROWS..., EV_BOX; the others untouched)."""
    G, h, lo, hi = scratch.normals, scratch.rhs, scratch.vec[5], scratch.vec[6]
    keep, ws = scratch.conflict, scratch.qp
    first_static = rows
    for r in range(rows):
        if scratch.source[r] < 0:
            first_static = r
            break
    ev[EV_STATIC_KEPT] = static_rows_feasible(G, h, rows, first_static, lo, hi, keep, ws)
    size = conflicting_rows(G, h, rows, lo, hi, keep, ws)
    if size == 0:
        ev[EV_SIZE] = -1
        return
    listed = 0
    box = 0
    for r in range(rows):
        if keep[r] and listed < CONFLICT_SLOTS:
            j = scratch.source[r]
            ev[EV_ROWS + listed] = sensed_index[sensed_ptr[i] + j] if j >= 0 else j
            listed += 1
    for f in range(BOX_FACES):
        if keep[rows + f]:
            box |= 1 << f
    ev[EV_SIZE] = listed
    ev[EV_BOX] = box


@nb.njit(cache=True, inline="always")
def begin_event(t, i, slack, rec):
    """A new event row for follower i's period beginning at t (its conflict columns
    zero); returns the row, or -1 past the table's capacity (counted)."""
    c = rec.counters
    c[C_INFEASIBLE_PERIODS] += 1
    e = rec.events_recorded[0]
    if e >= rec.events.shape[0]:
        c[C_EVENTS_DROPPED] += 1
        return -1
    rec.events_recorded[0] = e + 1
    rec.open_event[i] = e
    ev = rec.events[e]
    for col in range(EVENT_WIDTH):
        ev[col] = 0.0
    ev[EV_START] = ev[EV_END] = t
    ev[EV_FOLLOWER] = i
    ev[EV_TICKS] = 1
    ev[EV_MAX_SLACK] = slack
    return e


@nb.njit(cache=True, forceinline=False)
def open_period(t, i, slack, rows, scratch, sensed_ptr, sensed_index, rec):
    """Follower i's infeasible period begins at t: its conflict into a new event."""
    e = begin_event(t, i, slack, rec)
    if e >= 0:
        describe_conflict(i, rows, scratch, sensed_ptr, sensed_index, rec.events[e])


@nb.njit(cache=True, inline="always")
def opens_period(t, i, status, slack, rec):
    """Follower i's tick at t closes or extends its period; returns True where it opens
    one instead (left to the caller, which describes the conflict)."""
    if status != RELAXED:
        rec.in_period[i] = False
        rec.open_event[i] = -1
        return False
    if not rec.in_period[i]:
        rec.in_period[i] = True
        return True
    e = rec.open_event[i]
    if e < 0:  # a period past the table's capacity: counted when it began
        return False
    ev = rec.events[e]
    ev[EV_END] = t
    ev[EV_TICKS] += 1
    ev[EV_MAX_SLACK] = max(ev[EV_MAX_SLACK], slack)
    return False


@nb.njit(cache=True, inline="always")
def note_outcome(t, i, status, slack, rows, scratch, sensed_ptr, sensed_index, rec):
    """Follower i's tick at t into the event table: a period opened, extended or closed."""
    if opens_period(t, i, status, slack, rec):
        open_period(t, i, slack, rows, scratch, sensed_ptr, sensed_index, rec)


@nb.njit(cache=True, inline="always")
def stage_outcome(i, status, rows, scratch, sensed_ptr, sensed_index, rec, staged):
    """For a run on several threads: where follower i's tick opens a period, its
    conflict described into ``staged[i]`` while its rows are in its thread's scratch (what
    :func:`note_staged_outcome` records in follower order afterwards)."""
    if status == RELAXED and not rec.in_period[i]:
        ev = staged[i]
        for col in range(EVENT_WIDTH):
            ev[col] = 0.0
        describe_conflict(i, rows, scratch, sensed_ptr, sensed_index, ev)


@nb.njit(cache=True, inline="always")
def note_staged_outcome(t, i, status, slack, rec, staged):
    """:func:`note_outcome` with the conflict described beforehand (:func:`stage_outcome`):
    the same table, row for row."""
    if opens_period(t, i, status, slack, rec):
        e = begin_event(t, i, slack, rec)
        if e >= 0:
            for col in range(EV_STATIC_KEPT, EVENT_WIDTH):
                rec.events[e, col] = staged[i, col]
