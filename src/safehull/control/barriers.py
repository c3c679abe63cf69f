"""Safety rows of static barriers (walls and obstacles), beside the pair rows (48)-(61).

Every barrier gives follower i one ECBF row of relative degree 2 with the same poles K as
the pairs, written into the same buffer as the pair rows, so the QP (62) sees one list.
The disturbance term is the follower's own (a barrier does not move), so it is not split
as in (60): with h_ddot = (terms in x, v) - A (a + rho v + Delta) the row is

    A a <= K0 h + K1 h_dot + (curvature) - A rho v - ||A|| Delta_bar       (worst case)
    A (a + Delta_hat) <= ...              - ||A|| zeta_1                   (estimate, t >= T1)

Kinds (one row of the static table each, see :func:`static_barrier_table`):

- ``WALL``: a half-space n . x <= c. The follower's downwash ellipsoid (semi-axes
  D_s / 2 (1, 1, l)) stays inside when n . x <= c - (D_s / 2) ||Lambda n||; h is that
  distance, linear in x: h_dot = -n . v, h_ddot = -n . (a + rho v + Delta).
- ``SEGMENT``: a vertical wall between two points of the x-y plane, of half thickness w,
  as a capsule: h = d^2 - r^2 with d the horizontal distance to the segment and
  r = w + D_s / 2. Beside the segment d moves only with the normal part of v, so the row
  is the pair row (48)-(58) against the closest point moving with the tangential part of
  v; beyond an end it is the row against the end point. h is C^1 (its second derivative
  jumps where the two regions meet).
- ``SPHERE``: h = ||Lambda^-1 (x - o)||^2 - (R + D_s / 2)^2, the pair row (48) against a
  point at rest; sufficient, since ||x + Lambda w - o|| >= ||Lambda^-1 (x - o)|| - D_s / 2
  for ||w|| <= D_s / 2 and l >= 1.
- ``CYLINDER``: a vertical cylinder, h = ||(x - o)_xy||^2 - (R + D_s / 2)^2.

The derivation, with the wall's ECBF condition, is in docs/implementation-notes.md.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from safehull.control.ecbf import barrier, barrier_rate, ecbf_row

WALL, SEGMENT, SPHERE, CYLINDER = 0, 1, 2, 3
#: Columns of the static barrier table: kind, a (3), b (3), radius, metric (3).
STATIC_WIDTH = 11
_HORIZONTAL = np.array([1.0, 1.0, 0.0])


def static_barrier_table(walls, obstacles, safe_distance: float, metric: np.ndarray):
    """The static barriers as one (K, STATIC_WIDTH) array, walls first.

    Parameters
    ----------
    walls : sequence of ``("half_space", normal (3,), offset)`` or
        ``("segment", start (2,), end (2,), half_thickness)``, m
    obstacles : sequence of ``("sphere" | "cylinder", center (3,), radius)``, m
    safe_distance : D_s, m; metric : (3,) diag (Lambda^-1)^2
    """
    rows = []
    half = 0.5 * safe_distance
    scale = 1.0 / np.sqrt(metric)  # diag Lambda
    for wall in walls:
        row = np.zeros(STATIC_WIDTH)
        if wall[0] == "half_space":
            normal = np.asarray(wall[1], float)
            normal = normal / np.linalg.norm(normal)
            row[0] = WALL
            row[1:4] = normal
            row[4] = float(wall[2]) - half * np.linalg.norm(scale * normal)
        else:
            row[0] = SEGMENT
            row[1:3] = wall[1]
            row[4:6] = wall[2]
            row[7] = float(wall[3]) + half
            row[8:11] = _HORIZONTAL
        rows.append(row)
    for kind, center, radius in obstacles:
        row = np.zeros(STATIC_WIDTH)
        row[0] = SPHERE if kind == "sphere" else CYLINDER
        row[1:4] = center
        if kind != "sphere":
            row[3] = 0.0
        row[7] = float(radius) + half
        row[8:11] = metric if kind == "sphere" else _HORIZONTAL
        rows.append(row)
    return np.array(rows, dtype=float).reshape(len(rows), STATIC_WIDTH)


@nb.njit(cache=True, inline="always")
def closest_point(b, x, v, point, point_velocity):
    """The point of barrier b that follower (x, v) is measured against, and its velocity.

    SPHERE, CYLINDER: the center, at rest. SEGMENT: the horizontally closest point of the
    segment; beside it, it moves with the tangential part of v (so that x - q changes
    only with the normal part), at an end it is the end, at rest.
    """
    kind = int(b[0])
    for k in range(3):
        point[k] = b[1 + k]
        point_velocity[k] = 0.0
    if kind == SEGMENT:
        e0, e1 = b[4] - b[1], b[5] - b[2]
        length2 = e0 * e0 + e1 * e1
        s = ((x[0] - b[1]) * e0 + (x[1] - b[2]) * e1) / length2
        if s >= 1.0:
            point[0], point[1] = b[4], b[5]
        elif s > 0.0:
            point[0], point[1] = b[1] + s * e0, b[2] + s * e1
            along = (v[0] * e0 + v[1] * e1) / length2
            point_velocity[0], point_velocity[1] = along * e0, along * e1
    if kind != SPHERE:
        point[2] = x[2]  # horizontal distance: the metric's z weight is 0
        point_velocity[2] = v[2]


@nb.njit(cache=True, inline="always")
def static_margin(b, x, point, point_velocity):
    """Clearance of the follower's ellipsoid from barrier b, m (< 0: inside it)."""
    if int(b[0]) == WALL:
        return b[4] - (b[1] * x[0] + b[2] * x[1] + b[3] * x[2])
    closest_point(b, x, x, point, point_velocity)  # the velocity is not needed here
    return np.sqrt(barrier(x, point, b[8:11], 0.0)) - b[7]


@nb.njit(cache=True, inline="always")
def static_h_hdot(b, x, v, point, point_velocity):
    """(h, h_dot) of barrier b at (x, v): the safe-start test of Lemma 2.5."""
    if int(b[0]) == WALL:
        h = b[4] - (b[1] * x[0] + b[2] * x[1] + b[3] * x[2])
        return h, -(b[1] * v[0] + b[2] * v[1] + b[3] * v[2])
    closest_point(b, x, v, point, point_velocity)
    metric = b[8:11]
    return barrier(x, point, metric, b[7]), barrier_rate(x, point, v, point_velocity, metric)


@nb.njit(cache=True, inline="always")
def wall_row(n, offset, x, v, drag, gain_h, gain_hdot, term, delta_hat, row):
    """The ECBF row of the half-space n . x <= offset (unit n; the offset already holds the
    ellipsoid): h = offset - n . x, h_dot = -n . v, h_ddot = -n . (a + rho v + Delta):

        n . (a + Delta_hat) <= K0 h + K1 h_dot - n . rho v - term
    """
    h = offset - (n[0] * x[0] + n[1] * x[1] + n[2] * x[2])
    hdot = -(n[0] * v[0] + n[1] * v[1] + n[2] * v[2])
    drag_term = n[0] * drag[0] * v[0] + n[1] * drag[1] * v[1] + n[2] * drag[2] * v[2]
    own = n[0] * delta_hat[0] + n[1] * delta_hat[1] + n[2] * delta_hat[2]
    for k in range(3):
        row[k] = n[k]
    row[3] = gain_h * h + gain_hdot * hdot - drag_term - term - own


@nb.njit(cache=True, inline="always")
def static_row(b, x, v, drag, gain_h, gain_hdot, term, delta_hat, zeros, point, pv, row):
    """Follower's ECBF row for barrier b: unit normal and right-hand side into ``row``.

    ``term`` is Delta_bar (worst case) or zeta_1 with the own ``delta_hat`` (estimate;
    zeros otherwise), both on the follower's own disturbance: no split. The row is on
    the commanded acceleration a = u + g_bar (shift it for the literal input form).
    """
    if int(b[0]) == WALL:
        wall_row(b[1:4], b[4], x, v, drag, gain_h, gain_hdot, term, delta_hat, row)
        return
    closest_point(b, x, v, point, pv)
    # The pair row against (point, pv) with share 1 and half the pair's disturbance term:
    # share * (b0 - 2 ||A|| term / 2) = b0 - ||A|| term, the follower's own bound.
    ecbf_row(
        x, v, point, pv, drag, zeros, b[8:11], b[7], gain_h, gain_hdot, 1.0, 0.5 * term,
        delta_hat, row,
    )  # fmt: skip
