"""The order in which an infeasible safety QP gives rows up: pair rows first, walls and
obstacles last, the box never (docs/safety-methods.md, "When no command satisfies
every row").

:func:`safehull.control.qp.solve_safety_qp` answers an infeasible QP with the command
that violates every unit row by at most the same s* (erratum 8). A wall or an obstacle
does not move out of the way and does not brake for the follower: when the box and the
static rows alone can be met, they are kept exactly and only the pair rows are relaxed,
by the smallest uniform slack s_p that makes the rest feasible. :func:`relax_pairs_first`
finds s_p as a linear program (:mod:`safehull.control.qp_lp`, certified by weak duality)
and returns the projection of the nominal command onto {pair rows + s_p} and the static
rows and the box: the LP's vertex itself when that set is the vertex alone (checked by
its KKT conditions), else one certified projection at s_p. Where a certificate fails, a
bisection on the fast path (each step a certified projection) finds s_p instead.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from safehull.control.qp_dual import (
    CERT_TOL,
    FEAS_TOL,
    OPTIMAL,
    certified,
    load_box,
    projection_once,
)
from safehull.control.qp_exact import clip_to_box
from safehull.control.qp_lp import lp_minimal_violation, vertex_is_projection

#: Bisection on the pair slack stops at this relative width (of the slack found).
SLACK_REL_TOL = 1e-6
MAX_BISECTIONS = 60


@nb.njit(cache=True, inline="always")
def _load_rows(G, h, m, first_static, pair_shift, ws):
    """Unit rows into the workspace; the pair rows' right-hand sides raised by pair_shift
    (inf: the pair rows are out of play)."""
    for c in range(m):
        norm = np.sqrt(G[c, 0] ** 2 + G[c, 1] ** 2 + G[c, 2] ** 2)
        inv = 1.0 / norm if norm > 0.0 else 1.0
        for k in range(3):
            ws.rows[c, k] = G[c, k] * inv
        ws.rhs[c] = h[c] * inv + (pair_shift if c < first_static else 0.0)


@nb.njit(cache=True, forceinline=False)
def _feasible(G, h, m, first_static, shift, lo, hi, point, ws, max_iter, tol, cert):
    """Whether the pair rows + shift, the static rows and the box have a certified
    projection of ws.y0; it is left in ``point``. Not inlined, and the projection
    called (:func:`~safehull.control.qp.projection_once`): its code is compiled once."""
    _load_rows(G, h, m, first_static, shift, ws)
    load_box(ws, m, 3, lo, hi)
    if projection_once(ws, m + 6, 3, max_iter, tol) != OPTIMAL:
        return False
    clip_to_box(ws.y, lo, hi, point)
    return certified(ws, m, point, cert)


@nb.njit(cache=True, forceinline=False)
def relax_pairs_first(G, h, m, first_static, lo, hi, y0, out, ws):
    """An infeasible QP (62) answered in the order of what may be given up.

    Rows 0 .. first_static - 1 of (G, h) are pair rows, first_static .. m - 1 static
    (walls, obstacles). If the static rows and the box have a common point, ``out``
    receives the projection of y0 onto {pair rows relaxed by s_p} x {static rows} x box,
    s_p the smallest uniform slack (in distance, unit rows) for which that set is not
    empty (to CERT_TOL * S from the LP, or to SLACK_REL_TOL relative when its projection
    is taken just above it or found by bisection), and the function returns (True, s_p)
    with s_p the slack of the set projected onto. Otherwise the static
    rows contradict the box and it returns (False, 0.0) with ``out`` untouched (the
    caller keeps the all-rows minimal-violation command).
    """
    scale = 1e-300
    for k in range(3):
        scale = max(scale, abs(lo[k]), abs(hi[k]), abs(y0[k]))
        ws.y0[k] = y0[k]
    tol, cert = FEAS_TOL * scale, CERT_TOL * scale
    max_iter = 8 * (m + 7) + 32
    point = ws.points[0, :3]
    if not _feasible(G, h, m, first_static, np.inf, lo, hi, point, ws, max_iter, tol, cert):
        return False, 0.0
    for k in range(3):
        out[k] = point[k]
    # The LP: pair rows relaxed, statics kept, from the static-feasible point.
    _load_rows(G, h, m, first_static, 0.0, ws)
    load_box(ws, m, 3, lo, hi)
    certified, slack, vertex = lp_minimal_violation(ws, m, first_static, lo, hi, out, cert)
    if certified and slack > 0.0:
        if vertex and vertex_is_projection(ws, m, first_static, slack, cert):
            for k in range(3):
                out[k] = ws.points[1, k]
            return True, slack
        shift = slack + SLACK_REL_TOL * slack + tol
        if _feasible(G, h, m, first_static, shift, lo, hi, point, ws, max_iter, tol, cert):
            for k in range(3):
                out[k] = point[k]
            return True, shift
    for k in range(3):  # the LP's scratch overlaps it
        point[k] = out[k]
    # The static-feasible point meets the pair rows with the slack it needs: an upper bound.
    high = 0.0
    for c in range(first_static):
        norm = np.sqrt(G[c, 0] ** 2 + G[c, 1] ** 2 + G[c, 2] ** 2)
        if norm > 0.0:
            high = max(high, (G[c, 0] * point[0] + G[c, 1] * point[1] + G[c, 2] * point[2]
                              - h[c]) / norm)  # fmt: skip
        elif h[c] < 0.0:
            high = max(high, -h[c])
    for k in range(3):
        out[k] = point[k]
    low = 0.0
    for _ in range(MAX_BISECTIONS):
        if high - low <= SLACK_REL_TOL * high + tol:
            break
        mid = 0.5 * (low + high)
        if _feasible(G, h, m, first_static, mid, lo, hi, point, ws, max_iter, tol, cert):
            high = mid
            for k in range(3):
                out[k] = point[k]
        else:
            low = mid
    # ``out`` is the certified projection at the smallest feasible slack tried (or the
    # static-feasible point, if no smaller slack was feasible).
    return True, high
