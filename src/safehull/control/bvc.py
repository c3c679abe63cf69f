"""Buffered Voronoi cells (``safety.method = "bvc"``), (BVC1)-(BVC2) of
docs/safety-methods.md: the position-constraint baseline of on-board swarm avoidance
(Zhou, Wang, Bandyopadhyay & Schwager 2017), on the downwash metric.

Every control period follower i keeps to its half of each sensed pair's bisector, shrunk
by D_s / 2, in z = Lambda^-1 x, where the downwash ellipsoid is a ball of radius D_s / 2:

    n_z = (z_j - z_i) / ||z_j - z_i||,   n_z . z <= n_z . (z_i + z_j) / 2 - D_s / 2   (BVC1)

which is the half-space n . x <= c in x with n = Lambda^-1 n_z / ||Lambda^-1 n_z|| and
c = (n_z . (z_i + z_j) / 2 - D_s / 2) / ||Lambda^-1 n_z||. Two followers inside their own
cells are at least D_s apart. The cell is held as a wall through the period and kept by
the ECBF's wall row (control.barriers.wall_row, the paper's gains K):

    n . (a + Delta_hat) <= K0 h + K1 h_dot - n . rho v - term,  h = c - n . x      (BVC2)

At the period's start h = (||z_ij|| - D_s) / 2: each follower answers for half the gap
against a neighbour it takes to be at rest, so the cells move with the team and nothing
bounds what the neighbour does within a period (a baseline, no pair guarantee).
"""

from __future__ import annotations

import numba as nb
import numpy as np

BVC = 3


@nb.njit(cache=True, inline="always")
def cell_wall(x_i, x_j, metric, safe_distance, normal):
    """Follower i's cell face against j as a half-space n . x <= c (BVC1): the unit normal
    n (3,) into ``normal``; returns c (m), or NaN when the two coincide (no face)."""
    root0, root1, root2 = np.sqrt(metric[0]), np.sqrt(metric[1]), np.sqrt(metric[2])
    a0, a1, a2 = root0 * (x_j[0] - x_i[0]), root1 * (x_j[1] - x_i[1]), root2 * (x_j[2] - x_i[2])
    d = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if d == 0.0:
        return np.nan
    n0, n1, n2 = a0 / d, a1 / d, a2 / d  # n_z
    m0 = 0.5 * root0 * (x_i[0] + x_j[0])
    m1 = 0.5 * root1 * (x_i[1] + x_j[1])
    m2 = 0.5 * root2 * (x_i[2] + x_j[2])
    face = n0 * m0 + n1 * m1 + n2 * m2 - 0.5 * safe_distance
    # n_z . Lambda^-1 x = (Lambda^-1 n_z) . x: the normal in x, normalized
    w0, w1, w2 = root0 * n0, root1 * n1, root2 * n2
    length = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    normal[0], normal[1], normal[2] = w0 / length, w1 / length, w2 / length
    return face / length
