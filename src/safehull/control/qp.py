"""Certified solver for the per-follower safety QP (62).

    minimize   1/2 ||y - y0||^2
    subject to G y <= h          (ECBF rows, (61))
               lo <= y <= hi     (input box, (8))

The Hessian is the identity, so the solution is the Euclidean projection of y0 onto a
polytope of R^3. Two paths, and a certificate between them (and, before them, the warm
path of ``control/qp_warm.py``: the follower's last two active sets re-solved and certified
by the same KKT test; the fast path's certified answer is re-solved the same way on its own
set, so both give the same bits for the same set):

1. **Fast path.** The dual active-set method of Goldfarb and Idnani (Math. Programming 27,
   1983) specialised to H = I: it starts at the unconstrained minimum y0 (dual feasible),
   adds the most violated constraint and drops constraints whose multiplier would turn
   negative. With at most n = 3 active constraints the Gram systems are solved directly.
2. **Certificate.** Its answer is accepted only if it is a KKT point of (62) within the
   stated tolerance ``CERT_TOL * S`` (S the problem's scale, the largest of |y0|, |lo|,
   |hi|): every row satisfied, the command inside the box (it is clipped to the box, so a
   command outside the box is impossible by construction), multipliers non-negative,
   rows with a positive multiplier tight, and y0 - y equal to the multipliers' combination
   of the normals. A few dot products per solve. On nearly dependent rows the dual method
   can drive its multipliers to 1e8 and end far from the optimum while thinking it is
   optimal; the certificate catches it.
3. **Relaxed path** (certificate failed, iteration limit, or the rows contradict each
   other; first, for a follower whose last QP was infeasible, since a jam lasts): the
   minimal violation s* as a linear program in (y, s), solved by a primal active-set
   method and certified by weak duality (``control/qp_lp.py``); where that certificate
   fails (nearly opposite rows), s* exactly by the enumeration below restricted to the
   rows that matter, cutting planes from the LP's last iterate. The command is the LP's
   vertex when the relaxed set is that point alone (its KKT conditions checked), else the
   certified fast-path projection onto the rows relaxed by s*.
4. **Exact path** (``control/qp_exact.py``, ``control/qp_enumerate.py``: where those
   certificates fail). With three variables everything can be enumerated exactly:

   - the minimal violation ``s* = min over the box of max_c (g_c . y - h_c)`` (unit normals
     g_c) is a linear program whose optimum lies at a vertex of {(y, s)}: each axis free or
     at a bound, and one more active row than free axes. Every candidate vertex is clipped
     to the box and its true max violation evaluated, so every candidate is an upper
     bound and their minimum is s*, with no feasibility tolerance at all;
   - the projection onto ``{g_c . y <= h_c + max(s*, 0)} x box`` is the closest feasible
     point among the projections of y0 onto the affine hulls of at most three linearly
     independent constraints (Caratheodory: the optimum is one of them), computed by
     Gram-Schmidt (twice, for near-parallel rows) and checked against every row; the LP's
     minimizer is a feasible incumbent, so an answer always exists.

   When s* > 0 the rows contradict the box (erratum 8): the minimal-violation command is
   returned, status RELAXED with slack s*: the box kept (it is physical), every unit row
   violated by at most s*, and among such commands the closest to y0 (the limit of a
   slack weighted ever more heavily in the cost).

Everything is allocation-free: callers pass a :class:`~safehull.control.qp_dual.QPWorkspace`
made once (:func:`~safehull.control.qp_dual.make_workspace`).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from safehull.control.qp_dual import (
    CERT_TOL,
    FAILED,
    FEAS_TOL,
    OPTIMAL,
    RELAXED,
    certified,
    load_box,
    projection_once,
    solve_projection,
)
from safehull.control.qp_enumerate import robust_solve
from safehull.control.qp_exact import clip_to_box, minimal_violation_by_cuts
from safehull.control.qp_lp import lp_minimal_violation, vertex_is_projection
from safehull.control.qp_warm import (
    LAST,
    NO_SET,
    open_new_set,
    remember,
    remembers_a_set,
    slot_to_try,
    try_set,
)

__all__ = ["CERT_TOL", "FAILED", "FEAS_TOL", "OPTIMAL", "RELAXED", "solve_safety_qp"]

#: Relative tolerance of the exact enumeration's feasibility test: near round-off, since a
#: thin wedge (rows 1e-9 from parallel) turns a violation of 1e-13 S into an error of S / 10.
_ENUM_TOL = 1e-14
#: The LP's certificate (upper minus dual bound, times S): s* reported to 1e-12 S.
_LP_TOL = 1e-12


@nb.njit(cache=True, forceinline=False)
def shifted_projection(ws, m, shift, lo, hi, max_iter, scale, out):
    """The certified projection of ``ws.y0`` onto ``{g_c . y <= h_c + shift} x box`` by
    the fast path, into ``out``; the rows' right-hand sides are restored after (to one
    rounding, below the enumeration's tolerance) when it fails. Not inlined, and the
    projection called (:func:`projection_once`): the rare path compiles no copy of it.

    At s* the relaxed set has no interior (a point, a segment or a face): the dual active
    set meets rows that cancel each other, and counts one met once it is within its own
    tolerance; where it cannot settle, its certificate fails and the enumeration answers.
    """
    for c in range(m):
        ws.rhs[c] += shift
    if projection_once(ws, m + 6, 3, max_iter, FEAS_TOL * scale) == OPTIMAL:
        clip_to_box(ws.y, lo, hi, out)
        if certified(ws, m, out, CERT_TOL * scale):
            return True
    for c in range(m):
        ws.rhs[c] -= shift
    return False


@nb.njit(cache=True, inline="always")
def solve_safety_qp(G, h, m, lo, hi, y0, out, ws, jammed, memory):
    """Solve (62) with a certified answer; the minimal-violation command if infeasible.

    Parameters
    ----------
    G : (>= m, 3) safety row normals (only the first m rows are read)
    h : (>= m,) right-hand sides
    m : int, number of safety rows
    lo, hi : (3,) input box, ``lo < hi``
    y0 : (3,) nominal command
    out : (3,) receives the solution (always inside the box)
    ws : QPWorkspace with room for m rows
    jammed : bool, this follower's last QP was infeasible: start with the minimal-violation
        LP (a jam lasts: the fast path would only find again that the rows contradict each
        other), and take the fast path only if the LP finds them feasible. The answer is
        the same certified one either way; only the order of the paths changes.
    memory : (ACTIVE_SET_WIDTH,) int64, this follower's last two active sets
        (:mod:`safehull.control.qp_warm`), read and updated: re-solved first, certified
        (the warm path); the command is bit for bit the one the cold path gives where the
        remembered set is the cold path's own. ``make_active_sets`` for a fresh one; not
        read for a ``jammed`` follower.

    Returns
    -------
    status : int
        OPTIMAL: ``out`` is the projection of y0 onto the rows and the box, every unit row
        met within ``CERT_TOL * S`` (S = max |y0|, |lo|, |hi|). RELAXED: the rows contradict
        the box; ``out`` is the minimal-violation command (erratum 8): with unit normals
        ``s* = min over the box of max_c (g_c . y - h_c) > 0`` and ``out`` the projection
        of y0 onto ``{g_c . y <= h_c + s*} x box``. FAILED: a non-finite input (a NaN or an
        infinity in the rows or the nominal command); ``out`` is y0 clipped to the box.
    slack : float
        s*, the largest distance by which a unit safety row is violated (0 when OPTIMAL).
    fallback : bool
        The fast path's answer failed its certificate (or its verdict was refuted; for a
        ``jammed`` follower, the rows had a common point after all and no certified fast
        answer was found) and the exact enumeration gave the command: counted by the
        caller (``qp_fallback_steps``).
    """
    n = 3
    scale = 0.0
    finite = True
    for k in range(n):
        scale = max(scale, abs(lo[k]), abs(hi[k]), abs(y0[k]))
        finite = finite and np.isfinite(y0[k]) and np.isfinite(lo[k]) and np.isfinite(hi[k])
    scale = max(scale, 1e-300)
    max_iter = 8 * (m + 2 * n + 1) + 32
    claimed = False  # the fast path claimed an optimum its certificate refused: a fallback
    start = ws.y0
    status = FAILED
    slot, dual0, dual1, dual2 = LAST, 0.0, 0.0, 0.0
    # Up to three projections onto a known active set, certified, in one loop so that the
    # loop's compilation holds one copy of them (each inlined copy cost it 30-45 s,
    # measured): the remembered sets (the warm path, control/qp_warm.py), then the dual
    # method's own, whose answer it replaces (the same bits for the same set); only where
    # that is refused is the dual method's own answer certified.
    attempt = 0 if finite and not jammed and remembers_a_set(memory) else 2
    while attempt < 3:
        if attempt < 2:
            slot = slot_to_try(memory, attempt)
        else:
            for c in range(m):
                # Unit normals: the slack is then a distance, the same for every row.
                norm = np.sqrt(G[c, 0] ** 2 + G[c, 1] ** 2 + G[c, 2] ** 2)
                finite = finite and np.isfinite(norm) and np.isfinite(h[c])
                inv = 1.0 / norm if norm > 0.0 else 1.0
                for k in range(n):
                    ws.rows[c, k] = G[c, k] * inv
                ws.rhs[c] = h[c] * inv
            if not finite:
                clip_to_box(y0, lo, hi, out)
                return FAILED, 0.0, False
            load_box(ws, m, n, lo, hi)
            for k in range(n):
                ws.y0[k] = y0[k]
            if jammed:
                break
            status = solve_projection(ws, m + 2 * n, n, max_iter, FEAS_TOL * scale)
            if status != OPTIMAL:
                break
            dual0, dual1, dual2 = ws.y[0], ws.y[1], ws.y[2]
            slot = LAST if open_new_set(memory, ws, m) else -1
        if slot >= 0 and try_set(G, h, m, lo, hi, y0, out, ws, memory, slot, CERT_TOL * scale):
            if attempt < 2:
                remember(memory, slot)
            return OPTIMAL, 0.0, False
        if attempt == 2:  # the dual method's own answer, if certified; its set forgotten
            memory[LAST] = NO_SET
            ws.y[0], ws.y[1], ws.y[2] = dual0, dual1, dual2
            clip_to_box(ws.y, lo, hi, out)
            if certified(ws, m, out, CERT_TOL * scale):
                return OPTIMAL, 0.0, False
            break
        attempt += 1
    if not jammed:
        claimed = status != RELAXED
        start = ws.y  # the fast path's last iterate: near the conflict
        if not (np.isfinite(start[0]) and np.isfinite(start[1]) and np.isfinite(start[2])):
            start = ws.y0
    lp_ok, s_lp, vertex = lp_minimal_violation(ws, m, m, lo, hi, start, _LP_TOL * scale)
    if lp_ok and s_lp > FEAS_TOL * scale:
        if vertex and vertex_is_projection(ws, m, m, s_lp, CERT_TOL * scale):
            # The relaxed set is the LP's vertex alone: it is the command.
            clip_to_box(ws.points[1], lo, hi, out)
            return RELAXED, s_lp, claimed
        if shifted_projection(ws, m, s_lp, lo, hi, max_iter, scale, out):
            return RELAXED, s_lp, claimed
    elif jammed and lp_ok:  # the jam is over: the rows have a common point
        if projection_once(ws, m + 2 * n, n, max_iter, FEAS_TOL * scale) == OPTIMAL:
            clip_to_box(ws.y, lo, hi, out)
            if certified(ws, m, out, CERT_TOL * scale):
                return OPTIMAL, 0.0, False
        claimed = True
    s_known = s_lp
    if not lp_ok:
        # The LP's certificate failed (nearly opposite rows, a weakly active third): s*
        # exactly by cutting planes from its last iterate, then the cheap projection first.
        for k in range(n):
            ws.points[2, k] = ws.points[0, k]
        s_known = minimal_violation_by_cuts(ws, m, lo, hi, ws.points[2], _ENUM_TOL * scale)
        if s_known > FEAS_TOL * scale:
            if shifted_projection(ws, m, s_known, lo, hi, max_iter, scale, out):
                return RELAXED, s_known, claimed
    s_star = robust_solve(ws, m, lo, hi, _ENUM_TOL * scale, s_known)
    clip_to_box(ws.points[1], lo, hi, out)
    if s_star > FEAS_TOL * scale:
        return RELAXED, s_star, claimed
    # Feasible after all: the fast path's answer was refuted (or it gave up).
    return OPTIMAL, 0.0, True
