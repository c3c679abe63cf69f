"""Exact solver for the per-follower safety QP (62).

    minimize   1/2 ||y - y0||^2
    subject to G y <= h          (ECBF rows, (61))
               lo <= y <= hi     (input box, (8))

The Hessian is the identity, so the solution is the Euclidean projection of y0 onto a
polytope of R^3. We solve it with the dual active-set method of Goldfarb and Idnani
(Math. Programming 27, 1983) specialised to H = I: it starts at the unconstrained
minimum y0 (dual feasible), adds the most violated constraint, and drops constraints
whose multiplier would turn negative, so it ends in a finite number of steps at the
exact optimum. With at most n = 3 active constraints the small Gram systems are solved
directly by Cholesky; no factorization is carried between iterations.

When the rows contradict each other or the box (erratum 8), the method detects it (a
violated constraint that is a non-negative combination of active ones) and the
minimal-violation command is returned instead: the safety rows, scaled to unit normals,
get one shared slack s, ``G_c y / ||G_c|| <= h_c / ||G_c|| + s``, the box is kept (it is
physical), and s is as small as possible; among the commands achieving it, the closest
to y0. This is the limit of a slack weighted ever more heavily in the cost, computed
exactly (bisection on s with the exact feasibility test of the same routine) rather than
with a large finite weight, whose multipliers grow like the weight and lose all accuracy
on nearly dependent rows.

Everything is allocation-free: callers pass a :class:`QPWorkspace` made once.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

OPTIMAL = 0
RELAXED = 1
FAILED = 2

_FEAS_TOL = 1e-12
_DEP_TOL = 1e-14
MAX_DIM = 3


class QPWorkspace(NamedTuple):
    """Scratch arrays for :func:`solve_projection` and :func:`solve_safety_qp`.

    Sized for ``max_rows`` inequality rows in addition to the box.
    """

    rows: np.ndarray  # (max_rows + 2 * MAX_DIM + 1, MAX_DIM) constraint normals
    rhs: np.ndarray  # (max_rows + 2 * MAX_DIM + 1,)
    norms: np.ndarray  # (2 * max_rows + 2 * MAX_DIM + 1,) row norms, then row scales
    active: np.ndarray  # (MAX_DIM,) int64, indices of active rows
    mult: np.ndarray  # (MAX_DIM,) multipliers of the active rows
    gram: np.ndarray  # (MAX_DIM, MAX_DIM)
    vec: np.ndarray  # (3, MAX_DIM): r, z, rhs of the Gram system
    y: np.ndarray  # (MAX_DIM,) iterate
    y0: np.ndarray  # (MAX_DIM,)
    is_active: np.ndarray  # (max_rows + 2 * MAX_DIM + 1,) bool
    all_mult: np.ndarray  # (max_rows + 2 * MAX_DIM + 1,) multipliers of every row


def make_workspace(max_rows: int) -> QPWorkspace:
    """Workspace for problems with at most ``max_rows`` safety rows (plus the box)."""
    size = max_rows + 2 * MAX_DIM + 1
    return QPWorkspace(
        rows=np.zeros((size, MAX_DIM)),
        rhs=np.zeros(size),
        norms=np.zeros(size + max_rows),
        active=np.zeros(MAX_DIM, dtype=np.int64),
        mult=np.zeros(MAX_DIM),
        gram=np.zeros((MAX_DIM, MAX_DIM)),
        vec=np.zeros((3, MAX_DIM)),
        y=np.zeros(MAX_DIM),
        y0=np.zeros(MAX_DIM),
        is_active=np.zeros(size, dtype=np.bool_),
        all_mult=np.zeros(size),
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
def solve_projection(ws, m, n, max_iter):
    """Project ``ws.y0[:n]`` onto ``{y : rows[c] . y <= rhs[c], c < m}`` (dual active set).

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
                if norms[c] == 0.0 and rhs[c] < -_FEAS_TOL:
                    return RELAXED
                continue
            s = -rhs[c]
            for k in range(n):
                s += rows[c, k] * y[k]
            s /= norms[c]
            if s > worst:
                worst = s
                p = c
        scale = 1.0
        for k in range(n):
            scale = max(scale, abs(y[k]))
        if p < 0 or worst <= _FEAS_TOL * scale:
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
def _row_violation(ws, m, y):
    worst = -np.inf
    for c in range(m):
        v = ws.rows[c, 0] * y[0] + ws.rows[c, 1] * y[1] + ws.rows[c, 2] * y[2] - ws.rhs[c]
        worst = max(worst, v)
    return worst


@nb.njit(cache=True, inline="always")
def _set_rhs(ws, h, m, shift):
    for c in range(m):
        ws.rhs[c] = h[c] * ws.norms[m + 2 * 3 + 1 + c] + shift


@nb.njit(cache=True, inline="always")
def solve_safety_qp(G, h, m, lo, hi, y0, out, ws):
    """Solve (62) exactly; return the minimal-violation command if it is infeasible.

    Parameters
    ----------
    G : (>= m, 3) safety row normals (only the first m rows are read)
    h : (>= m,) right-hand sides
    m : int, number of safety rows
    lo, hi : (3,) input box, ``lo < hi``
    y0 : (3,) nominal command
    out : (3,) receives the solution
    ws : QPWorkspace with room for m rows

    Returns
    -------
    status : int
        OPTIMAL; RELAXED when the rows contradict each other or the box: ``out`` is then
        the minimal-violation command (erratum 8), i.e. with unit row normals
        ``s* = min over the box of max_c (G_c y - h_c)`` and ``out`` the projection of y0
        onto ``{G_c y <= h_c + s*} x box``, the limit of a slack weighted ever more heavily;
        FAILED if the iteration limit was hit (y0 clipped to the box is returned).
    slack : float
        s*, the largest distance by which a safety row is violated (0 when OPTIMAL).
    """
    n = 3
    max_iter = 8 * (m + 2 * n + 1) + 32
    scales = m + 2 * n + 1  # ws.norms[scales + c] keeps 1/||G_c|| for the rhs updates
    for c in range(m):
        # Unit normals: the slack is then a distance, the same for every row.
        norm = np.sqrt(G[c, 0] ** 2 + G[c, 1] ** 2 + G[c, 2] ** 2)
        scale = 1.0 / norm if norm > 0.0 else 1.0
        ws.norms[scales + c] = scale
        for k in range(n):
            ws.rows[c, k] = G[c, k] * scale
        ws.rhs[c] = h[c] * scale
    _load_box(ws, m, n, lo, hi)
    for k in range(n):
        ws.y0[k] = y0[k]
    # Phase 0 solves the QP. If it is infeasible: feasibility of {G y <= h + s} x box is
    # monotone in s and decided exactly by the dual method, so phase 1 bisects s between 0
    # (infeasible) and the violation of the clipped nominal command (feasible), and phase 2
    # projects at the smallest feasible s found. One call site keeps the compiled code small.
    phase = 0
    s_lo = s_hi = mid = 0.0
    for _ in range(256):
        status = solve_projection(ws, m + 2 * n, n, max_iter)
        if phase == 0:
            if status == OPTIMAL:
                for k in range(n):
                    out[k] = ws.y[k]
                return OPTIMAL, 0.0
            for k in range(n):
                out[k] = min(max(y0[k], lo[k]), hi[k])
            if status == FAILED:
                return FAILED, 0.0
            s_hi = max(0.0, _row_violation(ws, m, out))
            phase = 1
        elif phase == 1:
            if status == OPTIMAL:
                s_hi = mid
            else:
                s_lo = mid
        else:
            if status == OPTIMAL:
                for k in range(n):
                    out[k] = ws.y[k]
            return RELAXED, s_hi
        if s_hi - s_lo <= 1e-12 * (1.0 + s_hi):
            phase = 2
            _set_rhs(ws, h, m, s_hi)
        else:
            mid = 0.5 * (s_lo + s_hi)
            _set_rhs(ws, h, m, mid)
    return RELAXED, s_hi
