"""The minimal violation of an infeasible safety QP as a small linear program, solved by a
primal active-set method in four variables and certified by weak duality.

    minimize s   over (y, s)
    subject to   g_c . y - s <= h_c     relaxed rows (unit normals), c < relaxed
                 g_c . y     <= h_c     kept rows, relaxed <= c < m
                 lo <= y <= hi          the box

With every row relaxed its optimum is s* = min over the box of max_c (g_c . y - h_c)
(erratum 8); with the pair rows relaxed and the walls and obstacles kept it is the pair
slack s_p of :mod:`safehull.control.qp_priority`. The method walks from a feasible point
along the steepest descent of s within the constraints it touches (Bland's rule against
cycling, at most four of them independent), so a solve costs a few dot products per row
and step where the vertex enumeration of :func:`safehull.control.qp_exact.minimal_violation`
costs O(m^4).

Its answer is accepted only with a certificate that does not trust the method: the
point's true violation U (an upper bound on the optimum, evaluated at a point of the box
that meets the kept rows) and the dual bound L = min over the box of
sum_c mu_c (g_c . y - h_c) with the method's multipliers mu >= 0 (sum over the relaxed
rows 1), a lower bound on the optimum for any such mu (weak duality). U - L <= tol proves
U optimal to tol. Otherwise the caller enumerates.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from safehull.control.qp_exact import cholesky_solve, solve_small

#: Direction components and pivots below this (relative) are round-off.
_PIVOT_TOL = 1e-12


@nb.njit(cache=True, inline="always")
def _coef(ws, c, k, relaxed):
    """Component k of constraint c's normal in (y, s): a unit row (with -1 on s when it
    is relaxed) or a box face (rows m .. m + 5 of the workspace)."""
    if k < 3:
        return ws.rows[c, k]
    return -1.0 if c < relaxed else 0.0


@nb.njit(cache=True, inline="always")
def _project_cost(ws, q, relaxed, direction, mult):
    """The steepest descent of s inside the q working constraints ``ws.index[0:q]``.

    Solves (N N^T) r = N e_s by Cholesky (N the working normals), leaves the direction
    -(e_s - N^T r) in ``direction`` and the multipliers -r in ``mult`` (the KKT
    multipliers when the direction is zero: e_s + N^T mult = 0). False if the working
    normals are numerically dependent."""
    work, gram = ws.index, ws.points[3:7]
    rhs = ws.points[7]
    for a in range(q):
        ia = work[a]
        rhs[a] = _coef(ws, ia, 3, relaxed)
        for b in range(a + 1):
            ib = work[b]
            g = 0.0
            for k in range(4):
                g += _coef(ws, ia, k, relaxed) * _coef(ws, ib, k, relaxed)
            gram[a, b] = g
    if not cholesky_solve(gram, q, rhs, mult, _PIVOT_TOL * _PIVOT_TOL):
        return False
    for k in range(4):
        s = 1.0 if k == 3 else 0.0
        for a in range(q):
            s -= _coef(ws, work[a], k, relaxed) * mult[a]
        direction[k] = -s
    for a in range(q):
        mult[a] = -mult[a]
    return True


@nb.njit(cache=True, inline="always")
def _violation_bounds(ws, m, relaxed, lo, hi, y, mult, q, tol):
    """(U, L, kept_ok): the true largest relaxed-row violation at y, the weak-duality
    lower bound of the working multipliers, and whether y meets the kept rows (to tol)."""
    upper = -np.inf
    for c in range(relaxed):
        v = ws.rows[c, 0] * y[0] + ws.rows[c, 1] * y[1] + ws.rows[c, 2] * y[2] - ws.rhs[c]
        upper = max(upper, v)
    kept_ok = True
    for c in range(relaxed, m):
        v = ws.rows[c, 0] * y[0] + ws.rows[c, 1] * y[1] + ws.rows[c, 2] * y[2] - ws.rhs[c]
        kept_ok = kept_ok and v <= tol
    w0 = w1 = w2 = 0.0
    const = 0.0
    total = 0.0
    for a in range(q):
        c = ws.index[a]
        if c >= m or mult[a] <= 0.0:  # box faces are in the minimum over the box
            continue
        mu = mult[a]
        if c < relaxed:
            total += mu
        w0 += mu * ws.rows[c, 0]
        w1 += mu * ws.rows[c, 1]
        w2 += mu * ws.rows[c, 2]
        const -= mu * ws.rhs[c]
    if total <= 0.0:
        return upper, -np.inf, kept_ok
    lower = const + min(w0 * lo[0], w0 * hi[0]) + min(w1 * lo[1], w1 * hi[1])
    lower += min(w2 * lo[2], w2 * hi[2])
    return upper, lower / total, kept_ok


@nb.njit(cache=True, forceinline=False)
def lp_minimal_violation(ws, m, relaxed, lo, hi, start, tol):
    """min s over (y, s) as in the module docstring, from ``start`` (a point of the box
    meeting the kept rows; clipped to the box).

    Rows and box are in ``ws.rows`` / ``ws.rhs`` (unit rows 0 .. m - 1, the box as
    rows m .. m + 5 as :func:`safehull.control.qp_dual.load_box` lays it). Scratch:
    ``ws.index[0:4]``, ``ws.is_active``, ``ws.points[0]`` and ``ws.points[2:9]``.

    Returns (certified, s, vertex): when certified, s is the optimum to ``tol`` (an upper
    bound on it, the violation at ``ws.points[1, :3]``, a point of the box meeting the
    kept rows); when not, the caller must solve it another way. vertex: it ended on four
    working constraints (``ws.index[0:4]``, multipliers in ``ws.points[8]``), the case
    :func:`vertex_is_projection` can settle.
    """
    z, direction, mult, y = ws.points[0], ws.points[2], ws.points[8], ws.points[1]
    work = ws.index
    total = m + 6
    for k in range(3):
        z[k] = min(max(start[k], lo[k]), hi[k])
    s = -np.inf
    top = 0
    for c in range(relaxed):
        v = ws.rows[c, 0] * z[0] + ws.rows[c, 1] * z[1] + ws.rows[c, 2] * z[2] - ws.rhs[c]
        if v > s:
            s, top = v, c
    if relaxed == 0 or not np.isfinite(s):
        return False, 0.0, False
    z[3] = s
    q = 0
    work[q] = top
    q += 1
    for k in range(3):  # the box faces the start lies on
        if q < 4 and z[k] >= hi[k]:
            work[q] = m + 2 * k
            q += 1
        elif q < 4 and z[k] <= lo[k]:
            work[q] = m + 2 * k + 1
            q += 1
    for c in range(total):
        ws.is_active[c] = False
    for a in range(q):
        ws.is_active[work[a]] = True
    certified = False
    for _ in range(8 * total + 32):
        if not _project_cost(ws, q, relaxed, direction, mult):
            return False, 0.0, False
        size = 0.0
        for k in range(4):
            size = max(size, abs(direction[k]))
        if q < 4 and size > _PIVOT_TOL:
            # Move along the descent until a constraint blocks (ties: smallest index).
            step, block = np.inf, -1
            least = _PIVOT_TOL * size
            d0, d1, d2, d3 = direction[0], direction[1], direction[2], direction[3]
            for c in range(m):
                if ws.is_active[c]:
                    continue
                g0, g1, g2 = ws.rows[c, 0], ws.rows[c, 1], ws.rows[c, 2]
                sigma = 1.0 if c < relaxed else 0.0
                slope = g0 * d0 + g1 * d1 + g2 * d2 - sigma * d3
                if slope > least:
                    res = ws.rhs[c] - (g0 * z[0] + g1 * z[1] + g2 * z[2]) + sigma * z[3]
                    ratio = max(res, 0.0) / slope
                    if ratio < step:
                        step, block = ratio, c
            for c in range(m, total):  # box faces: +e_k <= hi_k, -e_k <= -lo_k
                if ws.is_active[c]:
                    continue
                k = (c - m) // 2
                sign = 1.0 if (c - m) % 2 == 0 else -1.0
                slope = sign * direction[k]
                if slope > least:
                    ratio = max(ws.rhs[c] - sign * z[k], 0.0) / slope
                    if ratio < step:
                        step, block = ratio, c
            if block < 0:
                return False, 0.0, False  # unbounded: impossible (a relaxed row, a box)
            for k in range(4):
                z[k] += step * direction[k]
            work[q] = block
            ws.is_active[block] = True
            q += 1
            continue
        # No descent inside the working set: optimal unless a multiplier is negative;
        # then drop the first such constraint (Bland).
        drop = -1
        for a in range(q):
            if mult[a] < -_PIVOT_TOL and (drop < 0 or work[a] < work[drop]):
                drop = a
        if drop < 0:
            certified = True
            break
        ws.is_active[work[drop]] = False
        for a in range(drop, q - 1):
            work[a] = work[a + 1]
        q -= 1
    if not certified:
        return False, 0.0, False
    for k in range(3):
        y[k] = min(max(z[k], lo[k]), hi[k])
    upper, lower, kept_ok = _violation_bounds(ws, m, relaxed, lo, hi, y, mult, q, tol)
    if not (kept_ok and upper - lower <= tol):  # also refuses NaN
        return False, 0.0, False
    return True, upper, q == 4


#: The vertex's certificate is accepted only while its multipliers stay below this (in
#: units of the unit normals): beyond it their round-off is not small against the test.
MAX_VERTEX_MULTIPLIER = 1e6


@nb.njit(cache=True, forceinline=False)
def vertex_is_projection(ws, m, relaxed, shift, tol):
    """Whether the LP's minimizer ``ws.points[1, :3]`` is itself the projection of
    ``ws.y0`` onto ``{g_c . y <= h_c + shift (c < relaxed), g_c . y <= h_c (kept)} x box``.

    It is when the LP ended at a vertex (four working constraints) with every multiplier
    positive: then its optimum is unique, the relaxed set at the optimum is that single
    point, and the normals of the working constraints span R^3 positively. The claim is
    checked, not assumed: each working constraint tight at the point (to tol), and
    y0 - y written as a non-negative combination nu of their normals (three of them solved
    for, the positive null combination of all four added until nu >= 0), the residual of
    y0 - y - sum nu_a n_a recomputed and within tol. Cheap (a 3x3 solve); False sends the
    caller to the general projection.
    """
    work, mult, y = ws.index, ws.points[8], ws.points[1]
    a, nu, v = ws.points[9:12], ws.points[2], ws.points[0]
    for i in range(4):
        if not (1e-9 < mult[i] < MAX_VERTEX_MULTIPLIER):
            return False
        c = work[i]
        b = ws.rhs[c] + (shift if c < relaxed else 0.0)
        r = ws.rows[c, 0] * y[0] + ws.rows[c, 1] * y[1] + ws.rows[c, 2] * y[2] - b
        if abs(r) > tol:
            return False
    for k in range(3):
        v[k] = ws.y0[k] - y[k]
    # Solve with three of the normals (leave out each in turn until the system is regular).
    solved, skip = False, 0
    while not solved and skip < 4:
        col = 0
        for i in range(4):
            if i == skip:
                continue
            for k in range(3):
                a[k, col] = ws.rows[work[i], k]
            col += 1
        for k in range(3):
            a[k, 3] = v[k]
        solved = solve_small(a, 3, nu)
        skip += 1
    if not solved:
        return False
    skip -= 1
    # nu (three entries) back in the order of the four, the left-out one zero, then
    # lifted along the positive null combination (the multipliers) until all are >= 0.
    nu[3] = 0.0
    for i in range(3, skip, -1):
        nu[i] = nu[i - 1]
    nu[skip] = 0.0
    lift = 0.0
    for i in range(4):
        lift = max(lift, -nu[i] / mult[i])
    total = 0.0
    for i in range(4):
        nu[i] += lift * mult[i]
        total += abs(nu[i])
    if not total < MAX_VERTEX_MULTIPLIER:
        return False
    for k in range(3):
        r = v[k]
        for i in range(4):
            r -= nu[i] * ws.rows[work[i], k]
        if not abs(r) <= tol:
            return False
    return True
