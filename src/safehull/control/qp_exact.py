"""The exact path of the safety QP (62), for three variables: what answers when the fast
dual active-set method's answer fails its certificate or the rows contradict the box.

- s* = min over the box of max_c (g_c . y - h_c) by enumerating the LP's candidate
  vertices (:func:`minimal_violation`);
- the projection of y0 onto {g_c . y <= h_c + max(s*, 0)} x box: first from the
  constraints tight at the LP's minimizer, certified by the normal cone, else by
  Caratheodory enumeration of one to three independent constraints
  (:func:`enumerate_projection`).

It works on the unit rows, right-hand sides and box faces the caller loaded into a
``qp_dual.QPWorkspace`` (``rows``, ``rhs``, ``y0``, ``y``) and its scratch (``index``,
``points``, ``vec``). See :mod:`safehull.control.qp` for the tolerances.
"""

from __future__ import annotations

import numba as nb
import numpy as np

MAX_DIM = 3
#: Unit normals whose Gram-Schmidt residual is below this are treated as dependent.
DEPENDENT_ROW_TOL = 1e-13


@nb.njit(cache=True, inline="always")
def clip_to_box(y, lo, hi, out):
    for k in range(3):
        out[k] = min(max(y[k], lo[k]), hi[k])


@nb.njit(cache=True, inline="always")
def first_combination(comb, k):
    """``comb[:k] = 0, 1, ..., k - 1``: the first subset of size k."""
    for j in range(k):
        comb[j] = j


@nb.njit(cache=True, inline="always")
def next_combination(comb, k, total):
    """Advance ``comb[:k]`` (increasing indices below ``total``); False after the last."""
    i = k - 1
    while i >= 0 and comb[i] == total - k + i:
        i -= 1
    if i < 0:
        return False
    comb[i] += 1
    for j in range(i + 1, k):
        comb[j] = comb[j - 1] + 1
    return True


@nb.njit(cache=True, inline="always")
def _picked_violation(ws, p, y, bound):
    """max (g_c . y - h_c) over the p safety rows listed in ``ws.index[14:]``; early exit."""
    worst = -np.inf
    for i in range(p):
        c = ws.index[14 + i]
        v = ws.rows[c, 0] * y[0] + ws.rows[c, 1] * y[1] + ws.rows[c, 2] * y[2] - ws.rhs[c]
        if v > worst:
            worst = v
            if worst > bound:
                return worst
    return worst


@nb.njit(cache=True, inline="always")
def box_range(ws, c, lo, hi):
    """(min, max) over the box of g_c . y - h_c."""
    low = high = -ws.rhs[c]
    for k in range(3):
        g = ws.rows[c, k]
        low += min(g * lo[k], g * hi[k])
        high += max(g * lo[k], g * hi[k])
    return low, high


@nb.njit(cache=True, inline="always")
def cholesky_solve(gram, q, rhs, x, floor):
    """Solve G x = rhs for the q x q symmetric positive definite G held in the lower
    triangle of ``gram`` (overwritten by its Cholesky factor L, G = L L^T).

    False (x undefined) if a squared pivot is at or below ``floor``: the rows that made G
    are numerically dependent."""
    for a in range(q):
        s = gram[a, a]
        for c in range(a):
            s -= gram[a, c] * gram[a, c]
        if s <= floor:
            return False
        d = np.sqrt(s)
        gram[a, a] = d
        for e in range(a + 1, q):
            t = gram[e, a]
            for c in range(a):
                t -= gram[e, c] * gram[a, c]
            gram[e, a] = t / d
    for a in range(q):
        s = rhs[a]
        for c in range(a):
            s -= gram[a, c] * x[c]
        x[a] = s / gram[a, a]
    for a in range(q - 1, -1, -1):
        s = x[a]
        for c in range(a + 1, q):
            s -= gram[c, a] * x[c]
        x[a] = s / gram[a, a]
    return True


@nb.njit(cache=True, inline="always")
def solve_small(a, f, x):
    """Solve the f x f system in the augmented matrix ``a`` (partial pivoting) into x.

    False if a pivot is zero or the solution is not finite (the candidate is skipped).
    """
    for col in range(f):
        piv = col
        for r in range(col + 1, f):
            if abs(a[r, col]) > abs(a[piv, col]):
                piv = r
        if a[piv, col] == 0.0:
            return False
        if piv != col:
            for c in range(f + 1):
                a[col, c], a[piv, c] = a[piv, c], a[col, c]
        for r in range(col + 1, f):
            factor = a[r, col] / a[col, col]
            for c in range(col, f + 1):
                a[r, c] -= factor * a[col, c]
    for r in range(f - 1, -1, -1):
        s = a[r, f]
        for c in range(r + 1, f):
            s -= a[r, c] * x[c]
        x[r] = s / a[r, r]
        if not np.isfinite(x[r]):
            return False
    return True


@nb.njit(cache=True, inline="always")
def _violation_at(ws, m, y):
    """(max_c (g_c . y - h_c), argmax) over all m unit rows."""
    worst, top = -np.inf, -1
    for c in range(m):
        v = ws.rows[c, 0] * y[0] + ws.rows[c, 1] * y[1] + ws.rows[c, 2] * y[2] - ws.rhs[c]
        if v > worst:
            worst, top = v, c
    return worst, top


@nb.njit(cache=True, forceinline=False)
def _enumerate_picked(ws, p, lo, hi, s_best):
    """min over the box of max over the p rows ``ws.index[14:14 + p]``, by their LP's
    candidate vertices: every pattern of free axes and axes at a bound, with one more
    active row than free axes (the differences of the active rows fix the free
    coordinates). Each candidate is clipped to the box and its true violation over the
    picked rows evaluated, so each is an upper bound and the optimal vertex is among them.

    ``ws.points[1]`` holds an incumbent with violation ``s_best`` over the picked rows;
    it is replaced by every better candidate. Returns the minimum found.
    """
    cand, best, a, comb, pick = (
        ws.points[0],
        ws.points[1],
        ws.points[9:12],
        ws.index[0:4],
        ws.index[14:],
    )
    rows, rhs = ws.rows, ws.rhs
    free_x = ws.vec[2]
    for mask in range(8):
        f = (mask & 1) + ((mask >> 1) & 1) + ((mask >> 2) & 1)
        k = f + 1
        if f > 0 and p < k:
            continue
        for assign in range(1 << (3 - f)):
            bit = 0
            for d in range(3):
                if not (mask >> d) & 1:
                    cand[d] = hi[d] if (assign >> bit) & 1 else lo[d]
                    bit += 1
            if f == 0:
                s = _picked_violation(ws, p, cand, s_best)
                if s < s_best:
                    s_best = s
                    for d in range(3):
                        best[d] = cand[d]
                continue
            first_combination(comb, k)
            while True:
                c0 = pick[comb[0]]
                for r in range(f):
                    c = pick[comb[r + 1]]
                    col = 0
                    b = rhs[c] - rhs[c0]
                    for d in range(3):
                        diff = rows[c, d] - rows[c0, d]
                        if (mask >> d) & 1:
                            a[r, col] = diff
                            col += 1
                        else:
                            b -= diff * cand[d]
                    a[r, f] = b
                if solve_small(a, f, free_x):
                    col = 0
                    for d in range(3):
                        if (mask >> d) & 1:
                            cand[d] = min(max(free_x[col], lo[d]), hi[d])
                            col += 1
                    s = _picked_violation(ws, p, cand, s_best)
                    if s < s_best:
                        s_best = s
                        for d in range(3):
                            best[d] = cand[d]
                if not next_combination(comb, k, p):
                    break
    return s_best


@nb.njit(cache=True, forceinline=False)
def minimal_violation(ws, m, lo, hi):
    """s* = min over the box of max_c (g_c . y - h_c), exactly, for the m unit rows in ws.

    Linear program in (y, s) solved by enumerating its candidate vertices
    (:func:`_enumerate_picked`) over every row that can be active. ``ws.y0`` must hold
    the nominal command.

    Returns s* (-inf when m = 0); ``ws.points[1, :3]`` holds a minimizer inside the box.
    ``ws.y`` (any point; the fast path's last iterate) seeds the first upper bound.
    """
    cand, best, pick = ws.points[0], ws.points[1], ws.index[14:]
    # Each row's own minimum over the box bounds s* from below (L); a row whose maximum
    # over the box is below L is below the max everywhere and never active: drop it.
    lower = -np.inf
    for c in range(m):
        low, _ = box_range(ws, c, lo, hi)
        lower = max(lower, low)
    p = np.int64(0)  # not a literal 0: see docs/design.md, decision 39
    for c in range(m):
        _, high = box_range(ws, c, lo, hi)
        if high >= lower - 1e-12 * (abs(lower) + abs(high)):
            pick[p] = c
            p += 1
    clip_to_box(ws.y0, lo, hi, best)
    s_best = _picked_violation(ws, p, best, np.inf)
    # The fast path's last iterate is often near the optimum: a tighter first bound makes
    # the early exit of every later candidate's evaluation more effective.
    clip_to_box(ws.y, lo, hi, cand)
    s = _picked_violation(ws, p, cand, s_best)
    if s < s_best:
        s_best = s
        for d in range(3):
            best[d] = cand[d]
    return _enumerate_picked(ws, p, lo, hi, s_best)


#: The cutting-plane enumeration starts from this many rows (the most violated at its
#: seed; on the jammed lattice three settle 99 % of the instances, docs/implementation-
#: notes.md) and gives up on it past ``_MAX_CUT_ROWS``.
_FIRST_CUT_ROWS = 3
_MAX_CUT_ROWS = 6


@nb.njit(cache=True, forceinline=False)
def minimal_violation_by_cuts(ws, m, lo, hi, seed, tol):
    """s* as :func:`minimal_violation`, enumerating only the rows that matter: a
    cutting-plane method over the exact enumeration.

    Start from the rows most violated at ``seed`` (a point near the optimum: the LP's
    last iterate), solve min over the box of max over those rows exactly, and check the
    minimizer against every row. Fewer rows give a smaller minimum, so the restricted
    minimum s_R is a lower bound on s* and the minimizer's true violation U an upper
    bound: U <= s_R + tol proves U = s* to tol. Otherwise the row most violated at the
    minimizer joins (it is not yet in: every picked row is below s_R there) and the
    restricted problem is solved again; past ``_MAX_CUT_ROWS`` rows (or with few rows
    anyway) the full enumeration answers. Where the LP's certificate fails on nearly
    opposite rows its last iterate is within 1e-6 of the optimum and three or four rows
    settle it: 50-100 candidates instead of the full enumeration's O(m^4).

    Returns s*; ``ws.points[1, :3]`` holds a minimizer inside the box (as
    :func:`minimal_violation`). ``seed`` must not alias ``ws.points[0:2]``.
    """
    if m <= _FIRST_CUT_ROWS:
        return minimal_violation(ws, m, lo, hi)
    best, pick = ws.points[1], ws.index[14:]
    clip_to_box(seed, lo, hi, best)
    # The most violated rows at the seed (a partial selection sort; m is small).
    p = np.int64(0)  # not a literal 0: see docs/design.md, decision 39
    for _ in range(_FIRST_CUT_ROWS):
        top, worst = -1, -np.inf
        for c in range(m):
            taken = False
            for i in range(p):
                taken = taken or pick[i] == c
            if taken:
                continue
            v = ws.rows[c, 0] * best[0] + ws.rows[c, 1] * best[1] + ws.rows[c, 2] * best[2]
            v -= ws.rhs[c]
            if top < 0 or v > worst:
                top, worst = c, v
        pick[p] = top
        p += 1
    while True:
        s_picked = _enumerate_picked(ws, p, lo, hi, _picked_violation(ws, p, best, np.inf))
        upper, top = _violation_at(ws, m, best)
        if upper <= s_picked + tol:
            return upper
        if p == _MAX_CUT_ROWS:
            return minimal_violation(ws, m, lo, hi)
        pick[p] = top
        p += 1
