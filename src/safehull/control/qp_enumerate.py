"""The exact projection of the safety QP by enumeration of active sets (Gram-Schmidt on the
picked rows, the normal-cone test), used where the fast solver's answer fails its KKT check."""

from __future__ import annotations

import numba as nb
import numpy as np

from safehull.control.qp_exact import (
    DEPENDENT_ROW_TOL,
    MAX_DIM,
    box_range,
    first_combination,
    next_combination,
)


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
        if norm <= DEPENDENT_ROW_TOL:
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


@nb.njit(cache=True, forceinline=False)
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
        first_combination(comb, size)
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
            if not next_combination(comb, size, count):
                break
    return False


@nb.njit(cache=True, forceinline=False)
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
        _, high = box_range(ws, c, lo, hi)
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
        first_combination(comb, size)
        while True:
            independent, d2 = _subset_projection(ws, m, shift, size)
            if independent:
                if d2 < best_d2 and _feasible(ws, m, total, cand, shift, tol):
                    best_d2 = d2
                    for d in range(3):
                        best[d] = cand[d]
            if not next_combination(comb, size, total):
                break
    return best_d2


@nb.njit(cache=True, forceinline=False)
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
        first_combination(comb, size)
        while True:
            independent, _ = _subset_projection(ws, m, shift, size)
            if independent and _feasible_all(ws, m, ws.points[0], shift, tol):
                for d in range(3):
                    trial[d] = ws.points[0][d]
                if _in_normal_cone(ws, m, shift, tol, trial):
                    for d in range(3):
                        y[d] = trial[d]
                    return True
            if not next_combination(comb, size, count):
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


@nb.njit(cache=True, forceinline=False)
def robust_solve(ws, m, lo, hi, tol, s_star):
    """The exact path's projection, at max(s*, 0) (s* known: the LP's or the cutting-plane
    enumeration's): onto the constraints tight at the LP's minimizer (``ws.points[1]``),
    else by enumeration.

    Returns s*; ``ws.points[1]`` holds the command.
    """
    shift = s_star if s_star > 0.0 else 0.0
    if not _projection_onto_tight_set(ws, m, shift, tol):
        # The LP's minimizer meets every row within s* by construction: a feasible incumbent.
        enumerate_projection(ws, m, shift, tol, _distance2(ws.points[1], ws.y0), lo, hi)
    return s_star
