"""The fast path of the safety QP (62): the dual active-set method of Goldfarb and
Idnani (Math. Programming 27, 1983) for H = I, the KKT certificate of its answer, and the
workspace every solver of the QP shares (see :mod:`safehull.control.qp` for the whole
solver and its tolerances)."""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from safehull.control.qp_exact import MAX_DIM, cholesky_solve

OPTIMAL = 0
RELAXED = 1
FAILED = 2

#: Relative tolerance (times the problem scale S) of a certified command: row violation,
#: box, stationarity and complementarity of the KKT conditions.
CERT_TOL = 1e-9
#: Relative tolerance of the fast path's own termination.
FEAS_TOL = 1e-12
_DEP_TOL = 1e-14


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
    if not cholesky_solve(gram, q, b, r, 1e-300):
        return -1.0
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


@nb.njit(cache=True, forceinline=False)
def projection_once(ws, m, n, max_iter, tol):
    """:func:`solve_projection` compiled once, for the rare paths (the relaxed QP's
    projection at s*, the pair-slack LP's projection and bisection, the conflict finder).
    The fast path inlines its own copy; each further inlined copy cost 7-20 s of
    compilation (measured), a call here costs nothing where it runs a few times a tick."""
    return solve_projection(ws, m, n, max_iter, tol)


@nb.njit(cache=True, inline="always")
def load_box(ws, start, n, lo, hi):
    """The box lo <= y <= hi as rows start .. start + 2n - 1 of the workspace."""
    for k in range(n):
        for c in range(MAX_DIM):
            ws.rows[start + 2 * k, c] = 0.0
            ws.rows[start + 2 * k + 1, c] = 0.0
        ws.rows[start + 2 * k, k] = 1.0
        ws.rhs[start + 2 * k] = hi[k]
        ws.rows[start + 2 * k + 1, k] = -1.0
        ws.rhs[start + 2 * k + 1] = -lo[k]


@nb.njit(cache=True, inline="always")
def certified(ws, m, out, tol):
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
