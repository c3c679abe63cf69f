"""Artificial potential fields (``safety.method = "apf"``), (APF1)-(APF3) of
docs/safety-methods.md: the baseline the paper's introduction sets itself against.

Each sensed follower, wall and obstacle closer than its range pushes follower i away
along the gradient of a repulsive potential of the gap g to it (Khatib 1986, on the
downwash metric):

    U(g) = k / 2 (1 / g - 1 / g0)^2  for 0 < g < g0, else 0                     (APF1)
    a_rep = -dU/dx_i = k (1 / g - 1 / g0) / g^2  dg/dx_i                        (APF2)
    y = clip(y0 + sum of a_rep, lo, hi)                                         (APF3)

with g = ||Lambda^-1 x_ij|| - D_s for a pair (dg/dx_i = Lambda^-2 x_ij / ||Lambda^-1 x_ij||),
the same against an obstacle's closest point with its own metric and keep-out, and
g = c - n . x for a wall (dg/dx = -n). No QP and no guarantee: a gap g <= 0 is floored at
``MIN_APF_GAP`` (the push saturates at the box), and the box clips the sum.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from safehull.control.barriers import WALL, closest_point, static_margin
from safehull.control.ecbf import barrier
from safehull.control.messages import SENSED

APF = 2
#: Gaps below this (m) are taken as this: the field is infinite at g = 0.
MIN_APF_GAP = 1e-6


@nb.njit(cache=True, inline="always")
def repulsion(gap, range_gap, gain):
    """-dU/dg of (APF1): k (1/g - 1/g0) / g^2 for g < g0 (0 beyond), m/s^2 per unit of
    dg/dx."""
    if gap >= range_gap:
        return 0.0
    g = max(gap, MIN_APF_GAP)
    return gain * (1.0 / g - 1.0 / range_gap) / (g * g)


@nb.njit(cache=True, inline="always")
def _push_from_point(x, point, metric, d2, keep_out, gain, range_gap, out):
    """Add (APF2) against a point at ``keep_out`` (the gap's zero) in ``metric``, at the
    squared distance ``d2`` = ||Lambda^-1 (x - point)||^2, to out; returns whether it
    pushed."""
    d = np.sqrt(d2)
    if d == 0.0:
        return False
    push = repulsion(d - keep_out, range_gap, gain)
    if push == 0.0:
        return False
    for k in range(3):
        out[k] += push * metric[k] * (x[k] - point[k]) / d
    return True


@nb.njit(cache=True, forceinline=False)
def apf_push(design, x, v, heard, point, point_velocity, out):
    """The sum of (APF2) over the sensed followers within the sensing radius, the walls and
    the obstacles into ``out`` (3,), m/s^2; returns how many pushed."""
    d, h = design, heard
    for k in range(3):
        out[k] = 0.0
    count = 0
    radius2 = d.sensing_radius * d.sensing_radius
    for j in range(h.counts[SENSED]):
        d2 = barrier(x, h.sensed_x[j], d.metric, 0.0)  # ||Lambda^-1 x_ij||^2
        if d2 > radius2:
            continue
        if _push_from_point(x, h.sensed_x[j], d.metric, d2, d.safe_distance, d.apf_gain,
                            d.apf_range, out):  # fmt: skip
            count += 1
    for b in range(d.barriers.shape[0]):
        row = d.barriers[b]
        if int(row[0]) == WALL:
            push = repulsion(static_margin(row, x, point, point_velocity), d.apf_range,
                             d.apf_gain)  # fmt: skip
            if push != 0.0:
                for k in range(3):
                    out[k] -= push * row[1 + k]
                count += 1
            continue
        closest_point(row, x, v, point, point_velocity)
        metric = row[8:11]
        if _push_from_point(x, point, metric, barrier(x, point, metric, 0.0), row[7],
                            d.apf_gain, d.apf_range, out):  # fmt: skip
            count += 1
    return count
