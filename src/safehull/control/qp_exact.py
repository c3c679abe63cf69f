"""The exact path of the safety QP (62), for three variables: what answers when the fast
dual active-set method's answer fails its certificate or the rows contradict the box.

- s* = min over the box of max_c (g_c . y - h_c) by enumerating the LP's candidate
  vertices (:func:`minimal_violation`);
- the projection of y0 onto {g_c . y <= h_c + max(s*, 0)} x box: first from the
  constraints tight at the LP's minimizer, certified by the normal cone, else by
  Caratheodory enumeration of one to three independent constraints
  (:func:`enumerate_projection`).

It works on the unit rows, right-hand sides and box faces the caller loaded into a
``qp.QPWorkspace`` (``rows``, ``rhs``, ``y0``, ``y``) and its scratch (``index``,
``points``, ``vec``). See :mod:`safehull.control.qp` for the tolerances.
"""

from __future__ import annotations

import numba as nb
import numpy as np

MAX_DIM = 3
#: Unit normals whose Gram-Schmidt residual is below this are treated as dependent.
_GS_DEP = 1e-13


@nb.njit(cache=True, inline="always")
def _clip_to_box(y, lo, hi, out):
    for k in range(3):
        out[k] = min(max(y[k], lo[k]), hi[k])


@nb.njit(cache=True, inline="always")
def _first_combination(comb, k):
    """``comb[:k] = 0, 1, ..., k - 1``: the first subset of size k."""
    for j in range(k):
        comb[j] = j


@nb.njit(cache=True, inline="always")
def _next_combination(comb, k, total):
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
def _box_range(ws, c, lo, hi):
    """(min, max) over the box of g_c . y - h_c."""
    low = high = -ws.rhs[c]
    for k in range(3):
        g = ws.rows[c, k]
        low += min(g * lo[k], g * hi[k])
        high += max(g * lo[k], g * hi[k])
    return low, high


@nb.njit(cache=True, inline="always")
def _solve_small(a, f, x):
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


@nb.njit(cache=True)
def minimal_violation(ws, m, lo, hi):
    """s* = min over the box of max_c (g_c . y - h_c), exactly, for the m unit rows in ws.

    Linear program in (y, s) solved by enumerating its candidate vertices: every pattern
    of free axes and axes at a bound, with one more active row than free axes (the
    differences of the active rows fix the free coordinates). Each candidate is clipped to
    the box and its true violation evaluated, so each is an upper bound on s*, and the
    optimal vertex is among them. ``ws.y0`` must hold the nominal command.

    Returns s* (-inf when m = 0); ``ws.points[1, :3]`` holds a minimizer inside the box.
    ``ws.y`` (any point; the fast path's last iterate) seeds the first upper bound.
    """
    cand, best, a, comb, pick = (
        ws.points[0],
        ws.points[1],
        ws.points[9:12],
        ws.index[0:4],
        ws.index[14:],
    )
    rows, rhs = ws.rows, ws.rhs
    # Each row's own minimum over the box bounds s* from below (L); a row whose maximum
    # over the box is below L is below the max everywhere and never active: drop it.
    lower = -np.inf
    for c in range(m):
        low, _ = _box_range(ws, c, lo, hi)
        lower = max(lower, low)
    p = 0
    for c in range(m):
        _, high = _box_range(ws, c, lo, hi)
        if high >= lower - 1e-12 * (abs(lower) + abs(high)):
            pick[p] = c
            p += 1
    _clip_to_box(ws.y0, lo, hi, best)
    s_best = _picked_violation(ws, p, best, np.inf)
    # The fast path's last iterate is often near the optimum: a tighter first bound makes
    # the early exit of every later candidate's evaluation more effective.
    _clip_to_box(ws.y, lo, hi, cand)
    s = _picked_violation(ws, p, cand, s_best)
    if s < s_best:
        s_best = s
        for d in range(3):
            best[d] = cand[d]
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
            _first_combination(comb, k)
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
                if _solve_small(a, f, free_x):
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
                if not _next_combination(comb, k, p):
                    break
    return s_best


@nb.njit(cache=True, inline="always")
def _excess(ws, m, c, y, shift, tol):
    """How far constraint c is violated at y beyond its tolerance (> 0: not met): a safety
    row (c < m) relaxed by ``shift``, within tol and the round-off of the shift."""
    b = ws.rhs[c]
    slack = tol
    if c < m:
        slack += 4e-16 * (abs(b) + abs(shift))
        b += shift
    return ws.rows[c, 0] * y[0] + ws.rows[c, 1] * y[1] + ws.rows[c, 2] * y[2] - b - slack


@nb.njit(cache=True, inline="always")
def _feasible(ws, m, total, y, shift, tol):
    """The constraints listed in ``ws.index[14:14 + total]`` are met at y (see _excess)."""
    for i in range(total):
        if _excess(ws, m, ws.index[14 + i], y, shift, tol) > 0.0:
            return False
    return True


@nb.njit(cache=True, inline="always")
def _gram_schmidt(ws, idx, comb, size):
    """Orthonormal basis Q (``ws.points[3:6]``) of the normals ``idx[comb[:size]]`` and the
    triangle T (``ws.points[6:9]``) with a_r = sum_j T[r, j] q_j. Applied twice, so that
    near-parallel rows keep small residuals. False if the normals are dependent."""
    q, tri, v = ws.points[3:6], ws.points[6:9], ws.points[0]
    for r in range(size):
        c = idx[comb[r]]
        for d in range(3):
            v[d] = ws.rows[c, d]
        for j in range(r):
            tri[r, j] = 0.0
        for _ in range(2):
            for j in range(r):
                coef = q[j, 0] * v[0] + q[j, 1] * v[1] + q[j, 2] * v[2]
                tri[r, j] += coef
                for d in range(3):
                    v[d] -= coef * q[j, d]
        norm = np.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
        if norm <= _GS_DEP:
            return False
        tri[r, r] = norm
        for d in range(3):
            q[r, d] = v[d] / norm
    return True


@nb.njit(cache=True, inline="always")
def _subset_projection(ws, m, shift, size):
    """Project y0 onto the affine hull of the constraints listed in ``ws.index`` (see QPWorkspace).

    ``ws.points[0]`` receives y0 - Q t and ``ws.vec[2]`` the coefficients t (see
    :func:`_gram_schmidt`). Returns (independent, |t|^2).
    """
    y0, cand, comb, pick = ws.y0, ws.points[0], ws.index[0:4], ws.index[14:]
    q, tri = ws.points[3:6], ws.points[6:9]
    t = ws.vec[2]
    rows, rhs = ws.rows, ws.rhs
    if not _gram_schmidt(ws, pick, comb, size):
        return False, 0.0
    for r in range(size):
        c = pick[comb[r]]
        b = rhs[c] + (shift if c < m else 0.0)
        s = rows[c, 0] * y0[0] + rows[c, 1] * y0[1] + rows[c, 2] * y0[2] - b
        for j in range(r):
            s -= tri[r, j] * t[j]
        t[r] = s / tri[r, r]
    d2 = 0.0
    for d in range(3):
        step = 0.0
        for r in range(size):
            step += t[r] * q[r, d]
        cand[d] = y0[d] - step
        d2 += step * step
    return True, d2


@nb.njit(cache=True, inline="always")
def _tight_constraints(ws, m, shift, tol, y, out):
    """Indices (into ``out``) of the constraints tight at y within tol (safety rows
    relaxed by ``shift``); their count, or -1 if more than 2 * MAX_DIM (degenerate)."""
    count = 0
    for c in range(m + 6):
        b = ws.rhs[c] + (shift if c < m else 0.0)
        r = ws.rows[c, 0] * y[0] + ws.rows[c, 1] * y[1] + ws.rows[c, 2] * y[2] - b
        if r >= -tol - (4e-16 * (abs(ws.rhs[c]) + abs(shift)) if c < m else 0.0):
            if count == 2 * MAX_DIM:
                return -1
            out[count] = c
            count += 1
    return count


@nb.njit(cache=True)
def _in_normal_cone(ws, m, shift, tol, y):
    """Whether y0 - y is a non-negative combination of the normals tight at y (KKT).

    Tries every independent subset of at most three tight constraints (Caratheodory: one
    suffices if any combination does): least squares by Gram-Schmidt, multipliers by back
    substitution, accepted when all are >= 0 and the residual is at round-off.
    """
    tight, comb, v = ws.index[8:14], ws.index[4:8], ws.vec[0]
    t, lam = ws.vec[1], ws.vec[2]
    q, tri = ws.points[3:6], ws.points[6:9]
    size_v = 0.0
    for d in range(3):
        v[d] = ws.y0[d] - y[d]
        size_v += v[d] * v[d]
    if size_v == 0.0:
        return True
    count = _tight_constraints(ws, m, shift, tol, y, tight)
    if count < 0:
        return False
    for size in range(1, min(3, count) + 1):
        _first_combination(comb, size)
        while True:
            if _gram_schmidt(ws, tight, comb, size):
                for r in range(size):
                    t[r] = q[r, 0] * v[0] + q[r, 1] * v[1] + q[r, 2] * v[2]
                res = 0.0
                for d in range(3):
                    e = v[d]
                    for r in range(size):
                        e -= t[r] * q[r, d]
                    res += e * e
                if res <= 1e-20 * size_v + tol * tol:
                    ok = True
                    for r in range(size - 1, -1, -1):
                        s = t[r]
                        for j in range(r + 1, size):
                            s -= tri[j, r] * lam[j]
                        lam[r] = s / tri[r, r]
                        ok = ok and lam[r] >= 0.0
                    if ok:
                        return True
            if not _next_combination(comb, size, count):
                break
    return False


@nb.njit(cache=True)
def enumerate_projection(ws, m, shift, tol, best_d2, lo, hi):
    """Projection of ``ws.y0`` onto ``{g_c . y <= h_c + shift} x box`` by enumeration.

    Candidates: y0 itself and its projections onto the affine hulls of every set of one
    to three linearly independent constraints (safety rows and box faces); the answer is
    the closest candidate that satisfies every constraint within ``tol``. Rows met
    everywhere in the box are left out (never tight, never violated there). ``ws.points[1]``
    must hold a feasible incumbent at squared distance ``best_d2``; it receives the
    answer. Gram-Schmidt is applied twice so that near-parallel rows keep small residuals.

    Returns the squared distance of the answer to y0.
    """
    y0, cand, best, comb, pick = ws.y0, ws.points[0], ws.points[1], ws.index[0:4], ws.index[14:]
    rhs = ws.rhs
    total = 0
    for c in range(m):
        _, high = _box_range(ws, c, lo, hi)
        if high - shift >= -tol - 4e-16 * (abs(rhs[c]) + abs(shift)):
            pick[total] = c
            total += 1
    for c in range(m, m + 6):
        pick[total] = c
        total += 1
    if _feasible(ws, m, total, y0, shift, tol):
        for d in range(3):
            best[d] = y0[d]
        return 0.0
    for size in range(1, 4):
        _first_combination(comb, size)
        while True:
            independent, d2 = _subset_projection(ws, m, shift, size)
            if independent:
                if d2 < best_d2 and _feasible(ws, m, total, cand, shift, tol):
                    best_d2 = d2
                    for d in range(3):
                        best[d] = cand[d]
            if not _next_combination(comb, size, total):
                break
    return best_d2


@nb.njit(cache=True)
def _projection_onto_tight_set(ws, m, shift, tol):
    """Whether a projection of y0 onto constraints tight at the LP's minimizer
    (``ws.points[1]``) is the answer; if so ``ws.points[1]`` receives it.

    The common case of an infeasible QP: the relaxed set at s* is a vertex or an edge,
    fixed by a few constraints tight at the LP's minimizer (often more of them than its
    dimension asks: at s* it just touches). For each independent subset of at most three
    of them, the projection of y0 onto its affine hull is the answer if it meets every
    constraint and y0 minus it lies in the normal cone there (the KKT conditions, checked
    over all constraints tight at it: on nearly opposite rows the multipliers come from
    another subset than the point). At most 41 small projections; otherwise the caller
    enumerates everything.
    """
    y, comb, pick, trial = ws.points[1], ws.index[0:4], ws.index[14:], ws.points[2]
    count = _tight_constraints(ws, m, shift, tol, y, pick)
    if count < 0:
        return False
    for size in range(1, min(3, count) + 1):
        _first_combination(comb, size)
        while True:
            independent, _ = _subset_projection(ws, m, shift, size)
            if independent and _feasible_all(ws, m, ws.points[0], shift, tol):
                for d in range(3):
                    trial[d] = ws.points[0][d]
                if _in_normal_cone(ws, m, shift, tol, trial):
                    for d in range(3):
                        y[d] = trial[d]
                    return True
            if not _next_combination(comb, size, count):
                break
    return False


@nb.njit(cache=True, inline="always")
def _feasible_all(ws, m, y, shift, tol):
    """Every safety row and box face is met at y (see _excess)."""
    for c in range(m + 6):
        if _excess(ws, m, c, y, shift, tol) > 0.0:
            return False
    return True


@nb.njit(cache=True, inline="always")
def _distance2(a, b):
    return (a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2


@nb.njit(cache=True)
def _robust_solve(ws, m, lo, hi, tol):
    """The exact path: s* by the vertex enumeration, then the projection at max(s*, 0).

    Returns s*; ``ws.points[1]`` holds the command.
    """
    s_star = minimal_violation(ws, m, lo, hi)
    shift = s_star if s_star > 0.0 else 0.0
    if not _projection_onto_tight_set(ws, m, shift, tol):
        # The LP's minimizer meets every row within s* by construction: a feasible incumbent.
        enumerate_projection(ws, m, shift, tol, _distance2(ws.points[1], ws.y0), lo, hi)
    return s_star
