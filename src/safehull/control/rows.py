"""The safety rows of one follower's QP (62), built from its own state and what it heard:
the ECBF rows for walls and obstacles, the braking rows (B4)-(B8) for sensed followers,
walls and obstacles, and a sensed follower's ECBF row on a stale message. Each writes
rows m, m + 1, ... of the follower's scratch (normals, right-hand sides, and each row's
origin for the explanation of an infeasible period) and returns the new row count.

The paper's ECBF pair row on a fresh message stays inlined in
:func:`safehull.control.follower.follower_law`; these are called (not inlined) so that a
run that never needs them never pays for their code.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from safehull.control.barriers import static_row, wall_row
from safehull.control.braking import braking_row, braking_static_row, pair_deceleration
from safehull.control.bvc import cell_wall
from safehull.control.ecbf import barrier, ecbf_row
from safehull.control.messages import SENSED
from safehull.control.staleness import (
    AS_RECEIVED,
    ROBUST,
    advance_message,
    message_error_bounds,
    stale_braking_margin,
    stale_pair_margin,
)

__all__ = [
    "append_pair_row",
    "braking_pair_rows",
    "braking_static_rows",
    "bvc_pair_rows",
    "stale_ecbf_row",
    "static_rows",
]


@nb.njit(cache=True, inline="always")
def append_pair_row(scratch, m, j, norm, margin):
    """Row m, written in ``scratch.rows[m]`` (unit normal and right-hand side) for sensed
    follower j, lowered by ``margin`` (on the unnormalized row, whose normal is ``norm``
    long: a stale message's, 0 for a fresh one) into the QP's normals and right-hand
    sides; returns m + 1."""
    if margin != 0.0:
        scratch.rows[m, 3] -= margin / norm if norm > 0.0 else margin
    for k in range(3):
        scratch.normals[m, k] = scratch.rows[m, k]
    scratch.rhs[m] = scratch.rows[m, 3]
    scratch.source[m] = j
    return m + 1


@nb.njit(cache=True, inline="always")
def _append_static_row(design, shift, scratch, m, source):
    """Row m from scratch.rows[m] (on a = u + g_bar) into the QP's normals and rhs, on the
    variable y of the input form (the literal form's variable is u), from ``source`` (a
    sensed slot j >= 0, or -1 - b for wall / obstacle b); returns m + 1."""
    lift = 0.0
    for k in range(3):
        scratch.normals[m, k] = scratch.rows[m, k]
        lift += scratch.rows[m, k] * design.gravity[k]
    scratch.rhs[m] = scratch.rows[m, 3] - (0.0 if shift else lift)
    scratch.source[m] = source
    return m + 1


@nb.njit(cache=True, inline="always")
def _message_errors(design, heard, j, literal):
    """(e_x, e_v) of sensed follower j's message for its age (control.staleness)."""
    d, h = design, heard
    g = np.sqrt(d.gravity[0] ** 2 + d.gravity[1] ** 2 + d.gravity[2] ** 2) if literal else 0.0
    return message_error_bounds(h.sensed_alpha[j], h.sensed_drag[j], h.sensed_v[j],
                                h.sensed_age[j], d.disturbance_bound, g)  # fmt: skip


@nb.njit(cache=True, forceinline=False)
def bvc_pair_rows(design, x, v, heard, term, own_hat, shift, scratch, m):
    """The buffered Voronoi cell rows (BVC1)-(BVC2) for the sensed followers within the
    sensing radius, from row m on; returns the new row count."""
    d, h = design, heard
    radius2 = d.sensing_radius * d.sensing_radius
    normal = scratch.vec[10]
    for j in range(h.counts[SENSED]):
        if barrier(x, h.sensed_x[j], d.metric, 0.0) > radius2:
            continue
        offset = cell_wall(x, h.sensed_x[j], d.metric, d.safe_distance, normal)
        if not np.isfinite(offset):
            continue  # coinciding: no face (the state is unsafe anyway)
        wall_row(normal, offset, x, v, d.drag, d.gain_h, d.gain_hdot, term, own_hat,
                 scratch.rows[m])  # fmt: skip
        m = _append_static_row(d, shift, scratch, m, j)
    return m


@nb.njit(cache=True, forceinline=False)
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
        m = _append_static_row(d, shift, scratch, m, -1 - b)
    return m


@nb.njit(cache=True, forceinline=False)
def braking_static_rows(design, x, v, term, own_hat, shift, scratch, m):
    """The braking rows (B5)-(B6) for the walls and obstacles, as :func:`static_rows`."""
    d = design
    point, point_velocity = scratch.vec[8], scratch.vec[9]
    for b in range(d.barriers.shape[0]):
        braking_static_row(d.barriers[b], x, v, d, term, own_hat, scratch.zeros, point,
                           point_velocity, scratch.rows[m])  # fmt: skip
        m = _append_static_row(d, shift, scratch, m, -1 - b)
    return m


@nb.njit(cache=True, forceinline=False)
def stale_ecbf_row(design, x, v, heard, j, share, term, own_hat, literal, scratch, m):
    """Row m: the ECBF row (56)-(60) for sensed follower j whose message is
    heard.sensed_age[j] > 0 old, on the message advanced by its age and (stale_rows ROBUST)
    lowered by the margin for what the age can hide (control.staleness); returns m + 1.
    Not inlined: fresh messages (every ideal link) never pay for its code."""
    d, h = design, heard
    age = h.sensed_age[j]
    x_j = scratch.vec[10]
    advance_message(h.sensed_x[j], h.sensed_v[j], age, x_j)
    norm = ecbf_row(
        x, v, x_j, h.sensed_v[j], d.drag, h.sensed_drag[j], d.metric, d.safe_distance,
        d.gain_h, d.gain_hdot, share, term, own_hat, scratch.rows[m],
    )  # fmt: skip
    margin = 0.0
    if d.stale_rows == ROBUST:
        e_x, e_v = _message_errors(d, h, j, literal)
        margin = stale_pair_margin(
            x, v, x_j, h.sensed_v[j], d.drag, h.sensed_drag[j], d.metric, d.gain_h,
            d.gain_hdot, share, term, own_hat, d.alpha, e_x, e_v,
        )  # fmt: skip
    return append_pair_row(scratch, m, j, norm, margin)


@nb.njit(cache=True, forceinline=False)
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
        stale = h.sensed_age[j] > 0.0 and d.stale_rows != AS_RECEIVED
        if stale:
            x_j = scratch.vec[10]
            advance_message(h.sensed_x[j], h.sensed_v[j], h.sensed_age[j], x_j)
        norm = braking_row(
            x, v, x_j, h.sensed_v[j], d.drag, h.sensed_drag[j], d.metric,
            d.safe_distance + d.braking_buffer, beta_i, beta_j, d.braking_gain, term, own_hat,
            scratch.rows[m],
        )  # fmt: skip
        margin = 0.0
        if stale and d.stale_rows == ROBUST:  # (B8): the margin for what the age can hide
            e_x, e_v = _message_errors(d, h, j, literal)
            margin = stale_braking_margin(
                x, v, x_j, h.sensed_v[j], d.drag, h.sensed_drag[j], d.metric,
                d.safe_distance + d.braking_buffer, beta_i, beta_j, d.braking_gain, term,
                own_hat, d.alpha, e_x, e_v,
            )  # fmt: skip
        m = append_pair_row(scratch, m, j, norm, margin)
    return m
