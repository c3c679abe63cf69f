"""Certified solver for the per-follower safety QP (62).

    minimize   1/2 ||y - y0||^2
    subject to G y <= h          (ECBF rows, (61))
               lo <= y <= hi     (input box, (8))

The Hessian is the identity, so the solution is the Euclidean projection of y0 onto a
polytope of R^3. Two paths, and a certificate between them:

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
3. **Robust path** (certificate failed, iteration limit, or the rows contradict each
   other). With three variables everything can be enumerated exactly:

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

Everything is allocation-free: callers pass a :class:`QPWorkspace` made once.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

OPTIMAL = 0
RELAXED = 1
FAILED = 2

#: Relative tolerance (times the problem scale S) of a certified command: row violation,
#: box, stationarity and complementarity of the KKT conditions.
CERT_TOL = 1e-9
#: Relative tolerance of the fast path's own termination.
_FEAS_TOL = 1e-12
#: Relative tolerance of the exact enumeration's feasibility test: near round-off, since a
#: thin wedge (rows 1e-9 from parallel) turns a violation of 1e-13 S into an error of S / 10.
_ENUM_TOL = 1e-14
_DEP_TOL = 1e-14
#: Unit normals whose Gram-Schmidt residual is below this are treated as dependent.
_GS_DEP = 1e-13
MAX_DIM = 3


class QPWorkspace(NamedTuple):
    """Scratch arrays for :func:`solve_projection` and :func:`solve_safety_qp`.

    Sized for ``max_rows`` inequality rows in addition to the box.
    """

    rows: np.ndarray  # (max_rows + 2 * MAX_DIM + 1, MAX_DIM) constraint normals
    rhs: np.ndarray  # (max_rows + 2 * MAX_DIM + 1,)
    norms: np.ndarray  # (max_rows + 2 * MAX_DIM + 1,) row norms
    active: np.ndarray  # (MAX_DIM,) int64, indices of active rows
    mult: np.ndarray  # (MAX_DIM,) multipliers of the active rows
    gram: np.ndarray  # (MAX_DIM, MAX_DIM)
    vec: np.ndarray  # (3, MAX_DIM): r, z, rhs of the Gram system
    y: np.ndarray  # (MAX_DIM,) iterate
    y0: np.ndarray  # (MAX_DIM,)
    is_active: np.ndarray  # (max_rows + 2 * MAX_DIM + 1,) bool
    all_mult: np.ndarray  # (max_rows + 2 * MAX_DIM + 1,) multipliers of every row
    # The exact path's scratch, packed in two arrays: every array of the workspace is
    # passed through the compiled team tick on every call, and nine more of them made the
    # whole loop 2.5x slower (measured), even where the exact path never runs.
    index: np.ndarray  # int64: [0:4] a subset, [4:8] a subset of tight ones, [8:14] tight
    #                    constraints, [14:] the constraints an enumeration uses
    points: np.ndarray  # (12, 4): rows 0-2 candidate, best, trial; 3-5 Gram-Schmidt basis
    #                     Q; 6-8 its triangle T; 9-11 the augmented matrix of a small solve


def make_workspace(max_rows: int) -> QPWorkspace:
    """Workspace for problems with at most ``max_rows`` safety rows (plus the box)."""
    size = max_rows + 2 * MAX_DIM + 1
    return QPWorkspace(
        rows=np.zeros((size, MAX_DIM)),
        rhs=np.zeros(size),
        norms=np.zeros(size),
        active=np.zeros(MAX_DIM, dtype=np.int64),
        mult=np.zeros(MAX_DIM),
        gram=np.zeros((MAX_DIM, MAX_DIM)),
        vec=np.zeros((3, MAX_DIM)),
        y=np.zeros(MAX_DIM),
        y0=np.zeros(MAX_DIM),
        is_active=np.zeros(size, dtype=np.bool_),
        all_mult=np.zeros(size),
        index=np.zeros(14 + size, dtype=np.int64),
        points=np.zeros((12, MAX_DIM + 1)),
    )


@nb.njit(cache=True, inline="always")
def _gram_solve(ws, q, n, p):
    """r = (N N^T)^-1 N n_p and z = n_p - N^T r for the q active rows; returns z.z.

    Returns -1.0 if the active normals are numerically dependent (never expected: an
    added row is independent by construction; kept as a guard).
    """
    rows, act, gram = ws.rows, ws.active, ws.gram
    r, z, b = ws.vec[0], ws.vec[1], ws.vec[2]
    for a in range(q):
        ia = act[a]
        s = 0.0
        for k in range(n):
            s += rows[ia, k] * rows[p, k]
        b[a] = s
        for c in range(a + 1):
            ic = act[c]
            g = 0.0
            for k in range(n):
                g += rows[ia, k] * rows[ic, k]
            gram[a, c] = g
    # Cholesky in place (lower triangle).
    for a in range(q):
        s = gram[a, a]
        for c in range(a):
            s -= gram[a, c] * gram[a, c]
        if s <= 1e-300:
            return -1.0
        d = np.sqrt(s)
        gram[a, a] = d
        for e in range(a + 1, q):
            t = gram[e, a]
            for c in range(a):
                t -= gram[e, c] * gram[a, c]
            gram[e, a] = t / d
    for a in range(q):
        s = b[a]
        for c in range(a):
            s -= gram[a, c] * r[c]
        r[a] = s / gram[a, a]
    for a in range(q - 1, -1, -1):
        s = r[a]
        for c in range(a + 1, q):
            s -= gram[c, a] * r[c]
        r[a] = s / gram[a, a]
    zz = 0.0
    for k in range(n):
        s = rows[p, k]
        for a in range(q):
            s -= rows[act[a], k] * r[a]
        z[k] = s
        zz += s * s
    return zz


@nb.njit(cache=True, inline="always")
def solve_projection(ws, m, n, max_iter, tol):
    """Project ``ws.y0[:n]`` onto ``{y : rows[c] . y <= rhs[c], c < m}`` (dual active set).

    ``tol`` is the absolute violation (in distance) below which a row counts as met.

    The solution is left in ``ws.y``; the multipliers in ``ws.all_mult`` (zero for
    inactive rows).

    Returns
    -------
    int
        OPTIMAL, or RELAXED when the rows are infeasible (``ws.y`` then holds the
        iterate at the moment of detection), or FAILED if ``max_iter`` was reached.
    """
    rows, rhs, norms = ws.rows, ws.rhs, ws.norms
    y, act, lam = ws.y, ws.active, ws.mult
    r, z = ws.vec[0], ws.vec[1]
    for k in range(n):
        y[k] = ws.y0[k]
    for c in range(m):
        s = 0.0
        for k in range(n):
            s += rows[c, k] * rows[c, k]
        norms[c] = np.sqrt(s)
        ws.is_active[c] = False
        ws.all_mult[c] = 0.0
    q = 0
    for _ in range(max_iter):
        # Most violated row, violation measured in distance (rows may be unnormalized).
        p = -1
        worst = 0.0
        for c in range(m):
            if ws.is_active[c] or norms[c] == 0.0:
                if norms[c] == 0.0 and rhs[c] < -tol:
                    return RELAXED
                continue
            s = -rhs[c]
            for k in range(n):
                s += rows[c, k] * y[k]
            s /= norms[c]
            if s > worst:
                worst = s
                p = c
        if p < 0 or worst <= tol:
            for a in range(q):
                ws.all_mult[act[a]] = lam[a]
            return OPTIMAL
        added = 0.0
        while True:
            zz = _gram_solve(ws, q, n, p) if q > 0 else 0.0
            if q == 0:
                for k in range(n):
                    z[k] = rows[p, k]
                zz = norms[p] * norms[p]
            if zz < 0.0:
                return FAILED
            # With n rows active any further row is dependent; round-off must not say
            # otherwise (it would also overflow the active set).
            dependent = q >= n or zz <= _DEP_TOL * norms[p] * norms[p]
            s = -rhs[p]
            for k in range(n):
                s += rows[p, k] * y[k]
            full = np.inf if dependent else s / zz
            part = np.inf
            drop = -1
            for a in range(q):
                if r[a] > 1e-14:
                    ratio = lam[a] / r[a]
                    if ratio < part:
                        part = ratio
                        drop = a
            if dependent and drop < 0:
                return RELAXED
            if part < full:
                if not dependent:
                    for k in range(n):
                        y[k] -= part * z[k]
                for a in range(q):
                    lam[a] -= part * r[a]
                added += part
                ws.is_active[act[drop]] = False
                for a in range(drop, q - 1):
                    act[a] = act[a + 1]
                    lam[a] = lam[a + 1]
                q -= 1
                continue
            for k in range(n):
                y[k] -= full * z[k]
            for a in range(q):
                lam[a] -= full * r[a]
            added += full
            act[q] = p
            lam[q] = added
            ws.is_active[p] = True
            q += 1
            break
    return FAILED


@nb.njit(cache=True, inline="always")
def _load_box(ws, start, n, lo, hi):
    for k in range(n):
        for c in range(MAX_DIM):
            ws.rows[start + 2 * k, c] = 0.0
            ws.rows[start + 2 * k + 1, c] = 0.0
        ws.rows[start + 2 * k, k] = 1.0
        ws.rhs[start + 2 * k] = hi[k]
        ws.rows[start + 2 * k + 1, k] = -1.0
        ws.rhs[start + 2 * k + 1] = -lo[k]


@nb.njit(cache=True, inline="always")
def _clip_to_box(y, lo, hi, out):
    for k in range(3):
        out[k] = min(max(y[k], lo[k]), hi[k])


@nb.njit(cache=True, inline="always")
def _certified(ws, m, out, tol):
    """Whether ``out`` (inside the box) with the fast path's multipliers is a KKT point.

    Primal feasibility of the m safety rows, non-negative multipliers, tight rows where a
    multiplier is positive, and stationarity y0 - y = sum lambda_c g_c, all within ``tol``.
    """
    r0 = ws.y0[0] - out[0]
    r1 = ws.y0[1] - out[1]
    r2 = ws.y0[2] - out[2]
    rows = ws.rows
    for c in range(m + 6):
        res = rows[c, 0] * out[0] + rows[c, 1] * out[1] + rows[c, 2] * out[2] - ws.rhs[c]
        if c < m and not res <= tol:  # also refuses NaN
            return False
        lam = ws.all_mult[c]
        if lam != 0.0:
            if lam < 0.0 or res < -tol:
                return False
            r0 -= lam * rows[c, 0]
            r1 -= lam * rows[c, 1]
            r2 -= lam * rows[c, 2]
    return abs(r0) <= tol and abs(r1) <= tol and abs(r2) <= tol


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
            for j in range(k):
                comb[j] = j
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
        for j in range(size):
            comb[j] = j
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
        for j in range(size):
            comb[j] = j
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
        for j in range(size):
            comb[j] = j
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


@nb.njit(cache=True, inline="always")
def solve_safety_qp(G, h, m, lo, hi, y0, out, ws):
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
        The fast path's answer failed its certificate (or its verdict was refuted) and the
        exact enumeration gave the command: counted by the caller (``qp_fallback_steps``).
    """
    n = 3
    scale = 0.0
    finite = True
    for k in range(n):
        scale = max(scale, abs(lo[k]), abs(hi[k]), abs(y0[k]))
        finite = finite and np.isfinite(y0[k]) and np.isfinite(lo[k]) and np.isfinite(hi[k])
    for c in range(m):
        # Unit normals: the slack is then a distance, the same for every row.
        norm = np.sqrt(G[c, 0] ** 2 + G[c, 1] ** 2 + G[c, 2] ** 2)
        finite = finite and np.isfinite(norm) and np.isfinite(h[c])
        inv = 1.0 / norm if norm > 0.0 else 1.0
        for k in range(n):
            ws.rows[c, k] = G[c, k] * inv
        ws.rhs[c] = h[c] * inv
    if not finite:
        _clip_to_box(y0, lo, hi, out)
        return FAILED, 0.0, False
    scale = max(scale, 1e-300)
    _load_box(ws, m, n, lo, hi)
    for k in range(n):
        ws.y0[k] = y0[k]
    max_iter = 8 * (m + 2 * n + 1) + 32
    status = solve_projection(ws, m + 2 * n, n, max_iter, _FEAS_TOL * scale)
    if status == OPTIMAL:
        _clip_to_box(ws.y, lo, hi, out)
        if _certified(ws, m, out, CERT_TOL * scale):
            return OPTIMAL, 0.0, False
    s_star = _robust_solve(ws, m, lo, hi, _ENUM_TOL * scale)
    _clip_to_box(ws.points[1], lo, hi, out)
    if s_star > _FEAS_TOL * scale:
        # Infeasible: a fallback only if the fast path had claimed an optimum.
        return RELAXED, s_star, status != RELAXED
    # Feasible after all: the fast path's answer was refuted (or it gave up).
    return OPTIMAL, 0.0, True
