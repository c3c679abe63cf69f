"""Why a safety QP (62) has no solution: an irreducible set of its rows and box faces that
contradict each other (docs/safety-methods.md, "Every infeasible period explained").

When no command meets every row within the box, the filter gives something up
(:mod:`safehull.control.qp_priority`). What it could not meet is told by an *irreducible
infeasible subset* (IIS): constraints that together admit no command, while every proper
subset does. The deletion filter (Chinneck & Dravnieks, ORSA J. Computing 3, 1991) finds
one: from the whole infeasible system, drop each constraint in turn and keep it out if the
rest is still infeasible. In R^3 Helly's theorem bounds an IIS at 4 members (rows and box
faces together), so an explanation names at most four things.

The constraints are the m unit safety rows and the box's six faces, visited in the order
box, pair rows, static rows: a box face stays in the set only when the rows alone do not
contradict each other, and among the rows a wall or obstacle is kept before a follower
when either explains the conflict (what a wall cannot do is move out of the way). Each
feasibility test is the fast path's projection; a test it cannot decide (iteration limit)
counts as feasible, so the set returned is always infeasible, at worst not irreducible.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from safehull.control.qp_dual import FEAS_TOL, RELAXED, projection_once

#: Constraints of a QP beside its rows: the box's faces +x, -x, +y, -y, +z, -z.
BOX_FACES = 6
#: Helly's number in R^3: no irreducible infeasible subset has more members.
MAX_CONFLICT = 4


@nb.njit(cache=True, inline="always")
def _load_constraint(G, h, m, lo, hi, c, ws, slot):
    """Constraint c (c < m: unit row c of (G, h); else box face c - m) into ws row slot."""
    if c < m:
        norm = np.sqrt(G[c, 0] ** 2 + G[c, 1] ** 2 + G[c, 2] ** 2)
        inv = 1.0 / norm if norm > 0.0 else 1.0
        for k in range(3):
            ws.rows[slot, k] = G[c, k] * inv
        ws.rhs[slot] = h[c] * inv
        return
    face = c - m
    axis, upper = face // 2, face % 2 == 0
    for k in range(3):
        ws.rows[slot, k] = 0.0
    ws.rows[slot, axis] = 1.0 if upper else -1.0
    ws.rhs[slot] = hi[axis] if upper else -lo[axis]


@nb.njit(cache=True, forceinline=False)
def _infeasible(G, h, m, lo, hi, keep, ws, tol):
    """Whether the constraints marked in ``keep`` (m rows, then the box faces) admit no
    common point, by the fast path's verdict (undecided counts as feasible). Not inlined,
    and the projection called (:func:`~safehull.control.qp.projection_once`): compiled
    once, not once per caller (~10 s each)."""
    count = np.int64(0)  # not a literal 0: see docs/design.md, decision 39
    for c in range(m + BOX_FACES):
        if keep[c]:
            _load_constraint(G, h, m, lo, hi, c, ws, count)
            count += 1
    return projection_once(ws, count, 3, 8 * count + 32, tol) == RELAXED


@nb.njit(cache=True, inline="always")
def _tolerance(lo, hi, ws):
    """The feasibility tolerance FEAS_TOL S, S the box's scale (every command lies in the
    box); the projections start from the box's centre."""
    scale = 1e-300
    for k in range(3):
        scale = max(scale, abs(lo[k]), abs(hi[k]))
        ws.y0[k] = 0.5 * (lo[k] + hi[k])
    return FEAS_TOL * scale


@nb.njit(cache=True, forceinline=False)
def conflicting_rows(G, h, m, lo, hi, keep, ws):
    """An irreducible infeasible subset of the rows of (62) and the box faces.

    Parameters
    ----------
    G : (>= m, 3), h : (>= m,) the safety rows G y <= h (the pair rows first, then the
        walls and obstacles)
    lo, hi : (3,) the input box
    keep : (>= m + BOX_FACES,) bool, receives the subset: keep[c] for row c < m, keep[m + f]
        for box face f (+x, -x, +y, -y, +z, -z)
    ws : QPWorkspace with room for m rows (its contents are overwritten)

    Returns
    -------
    int : the subset's size (at most MAX_CONFLICT for a correct verdict), or 0 when the
        whole system is feasible by the fast path's test (nothing to explain).
    """
    tol = _tolerance(lo, hi, ws)
    total = m + BOX_FACES
    for c in range(total):
        keep[c] = True
    if not _infeasible(G, h, m, lo, hi, keep, ws, tol):
        for c in range(total):
            keep[c] = False
        return 0
    size = total
    for step in range(total):
        # The box's faces first, then the pair rows, then the static rows.
        c = m + step if step < BOX_FACES else step - BOX_FACES
        keep[c] = False
        if _infeasible(G, h, m, lo, hi, keep, ws, tol):
            size -= 1  # not needed: the rest still contradict each other
        else:
            keep[c] = True
    return size


@nb.njit(cache=True, forceinline=False)
def static_rows_feasible(G, h, m, first_static, lo, hi, keep, ws):
    """Whether the static rows (first_static .. m - 1) and the box have a common point:
    the condition under which an infeasible QP keeps every wall and obstacle row
    (:func:`safehull.control.qp_priority.relax_pairs_first`). ``keep`` is overwritten."""
    tol = _tolerance(lo, hi, ws)
    for c in range(m + BOX_FACES):
        keep[c] = c >= first_static
    return not _infeasible(G, h, m, lo, hi, keep, ws, tol)
