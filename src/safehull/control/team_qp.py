"""The team's QP (C1)-(C3) of :mod:`safehull.control.central`, solved by OSQP.

OSQP (Stellato et al. 2020, ADMM on the sparse KKT system) was chosen by measurement
(benchmarks/bench_central.py): on the team QPs of a crowd it is warm-started from the last
period's solution and duals, re-uses its factorization's structure while the pair list
stays the same (``update``), and its polishing step returns the active set's exact
solution; Clarabel (interior point) solves the same QPs cold every period. Every answer
is checked here, not trusted: a solution counts as OPTIMAL only if every row and the box
hold within ``tolerance``; otherwise (or where OSQP finds the rows infeasible) the least
uniform violation s* of the pair rows is found by an LP (HiGHS), with the walls, obstacles
and boxes kept where they can be, and the QP is solved again with the pair rows moved
out by s* (C3).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
from scipy import sparse

from safehull.control.qp import FAILED, OPTIMAL, RELAXED

#: A row counts as met within this times (1 + the largest |y0| or bound), m/s^2.
TOLERANCE = 1e-6

_SETTINGS = dict(verbose=False, eps_abs=1e-7, eps_rel=1e-7, polishing=True, max_iter=20000,
                 warm_starting=True)  # fmt: skip


class TeamSolution(NamedTuple):
    """Each follower's filtered command and outcome of one team QP."""

    y: np.ndarray  # (N, 3) filtered commands on the box's variable y, m/s^2
    status: np.ndarray  # (N,) int64: OPTIMAL, RELAXED (a row of its gave up s*), FAILED
    slack: np.ndarray  # (N,) s* where RELAXED, else 0, m/s^2
    rows: np.ndarray  # (N,) int64: the rows that involve the follower


class TeamQP:
    """OSQP on (C1)-(C2) for n followers, warm-started from one period to the next.

    The QP's pattern is the pair list (every pair of sensing candidates, rows out of the
    radius with an infinite right-hand side) and the wall rows' owners: while it stays,
    each period only updates OSQP's values. ``stats`` counts setups, updates, relaxed and
    failed periods and OSQP's iterations; ``solve_times`` holds each period's time in
    :meth:`solve`, s.
    """

    def __init__(self, n: int):
        self.n = n
        self._solver = None
        self._pattern: _Pattern | None = None
        self._x = None
        self._y = None
        self.stats = {"setups": 0, "updates": 0, "relaxed": 0, "iterations": 0, "failed": 0}
        self.solve_times: list[float] = []

    def solve(self, rows) -> TeamSolution:
        """The team's commands for the rows of :func:`safehull.control.team.team_rows`."""
        t0 = time.perf_counter()
        try:
            return self._solve(rows)
        finally:
            self.solve_times.append(time.perf_counter() - t0)

    def _solve(self, rows) -> TeamSolution:
        n = self.n
        p, s = int(rows.counts[0]), int(rows.counts[1])
        pair, pair_rows = rows.pair[:p], rows.pair_rows[:p]
        owner, static_rows = rows.owner[:s], rows.static_rows[:s]
        y0 = rows.nominal.reshape(-1)
        bound = np.repeat(rows.bound, 3)
        b = np.concatenate([pair_rows[:, 3], static_rows[:, 3]])
        active = np.isfinite(b)
        count = np.zeros(n, dtype=np.int64)
        np.add.at(count, pair[active[:p]].ravel(), 1)
        np.add.at(count, owner[active[p:]], 1)
        status = np.full(n, OPTIMAL, dtype=np.int64)
        slack = np.zeros(n)
        clipped = np.clip(y0, -bound, bound)
        finite = (np.isfinite(y0).all() and np.isfinite(pair_rows[:, :3]).all()
                  and np.isfinite(static_rows).all() and not np.isnan(b).any())  # fmt: skip
        if not finite:
            self.stats["failed"] += 1
            status[:] = FAILED
            return TeamSolution(clipped.reshape(n, 3), status, slack, count)
        if not active.any():
            return TeamSolution(clipped.reshape(n, 3), status, slack, count)
        normals = np.concatenate([np.hstack([pair_rows[:, :3], -pair_rows[:, :3]]).ravel(),
                                  static_rows[:, :3].ravel()])  # fmt: skip
        if self._pattern is None or not self._pattern.matches(pair, owner):
            self._pattern = _Pattern(n, pair, owner)
            self._solver = None
        pattern = self._pattern
        scale = 1.0 + max(float(np.abs(y0).max()), float(bound.max()))
        tol = TOLERANCE * scale
        if _violation(pattern, normals, b, clipped) <= 0.0:
            # The box's projection meets every row: it is the optimum (and the solver,
            # asked, would only approximate it).
            return TeamSolution(clipped.reshape(n, 3), status, slack, count)
        y = self._osqp(pattern, normals, b, y0, bound)
        if y is not None and _violation(pattern, normals, b, y) <= tol:
            return TeamSolution(y.reshape(n, 3), status, slack, count)
        # (C3): the least uniform violation of the pair rows (then of every row).
        self.stats["relaxed"] += 1
        A = pattern.matrix(normals)
        kept = np.nonzero(active)[0]
        s_star, pairs_only = _minimal_violation(A[kept], b[kept], int(active[:p].sum()), bound)
        lifted = b.copy()
        lifted[: p if pairs_only else p + s] += s_star + tol
        y = self._osqp(pattern, normals, lifted, y0, bound)
        if y is None:  # not even the lifted rows: the box's projection, marked failed
            self.stats["failed"] += 1
            status[:] = FAILED
            return TeamSolution(clipped.reshape(n, 3), status, slack, count)
        over = (A @ y - b > tol) & active
        gave_up = np.zeros(n, dtype=bool)
        gave_up[pair[over[:p]].ravel()] = True
        gave_up[owner[over[p:]]] = True
        status[gave_up] = RELAXED
        slack[gave_up] = s_star
        return TeamSolution(y.reshape(n, 3), status, slack, count)

    def _osqp(self, pattern, normals, b, y0, bound):
        """OSQP on min ||y - y0||^2 / 2, rows <= b, |y| <= bound; None where it did not
        solve. The pattern's solver is set up once and updated after."""
        import osqp

        values = pattern.values(normals)
        lower = np.concatenate([np.full(b.size, -np.inf), -bound])
        upper = np.concatenate([b, bound])
        if self._solver is None:
            self._solver = osqp.OSQP()
            K = pattern.csc(values)
            self._solver.setup(_identity(y0.size), -y0, K, lower, upper, **_SETTINGS)
            self.stats["setups"] += 1
            if self._x is not None and self._x.size == y0.size:
                self._solver.warm_start(x=self._x)
        else:
            self._solver.update(q=-y0, l=lower, u=upper, Ax=values)
            self.stats["updates"] += 1
        result = self._solver.solve(raise_error=False)
        self.stats["iterations"] += int(result.info.iter)
        if result.info.status_val not in (1, 2) or not np.isfinite(result.x).all():
            return None  # 1 solved, 2 solved inaccurately: both checked by the caller
        self._x = result.x.copy()
        return np.clip(result.x, -bound, bound)


class _Pattern:
    """The sparsity of (C2) with the box for one pair list and wall-row owners: the
    matrix in OSQP's CSC form and where each row's normal entry lands in it."""

    def __init__(self, n, pair, owner):
        self.pair, self.owner = pair.copy(), owner.copy()
        p, s = pair.shape[0], owner.shape[0]
        k = np.arange(3)
        rows = np.concatenate([np.repeat(np.arange(p), 6), np.repeat(p + np.arange(s), 3),
                               p + s + np.arange(3 * n)])  # fmt: skip
        cols = np.concatenate([
            np.hstack([3 * pair[:, :1] + k, 3 * pair[:, 1:] + k]).ravel(),
            (3 * owner[:, None] + k).ravel(),
            np.arange(3 * n),
        ])  # fmt: skip
        self.shape = (p + s + 3 * n, 3 * n)
        order = np.lexsort((rows, cols))  # CSC: by column, then row
        self.order = order
        self.indices = rows[order].astype(np.int32)
        self.indptr = np.searchsorted(cols[order], np.arange(3 * n + 1)).astype(np.int32)
        self.rows, self.cols, self.n_rows = rows, cols, p + s
        self.box = np.ones(3 * n)

    def matches(self, pair, owner) -> bool:
        return np.array_equal(self.pair, pair) and np.array_equal(self.owner, owner)

    def values(self, normals):
        """The matrix's values in CSC order, from the rows' entries (pair rows: the normal
        on y_i, its negative on y_j; wall rows: the normal on y_owner) and the box's ones."""
        return np.concatenate([normals, self.box])[self.order]

    def csc(self, values):
        return sparse.csc_matrix((values, self.indices, self.indptr), shape=self.shape)

    def matrix(self, normals):
        """The rows alone (no box) as a CSR matrix on y."""
        m = self.n_rows
        keep = self.rows < m
        return sparse.csr_array((normals, (self.rows[keep], self.cols[keep])),
                                shape=(m, self.shape[1]))  # fmt: skip


def _identity(size):
    eye = sparse.identity(size, format="csc")
    return sparse.csc_matrix((eye.data, eye.indices.astype(np.int32),
                              eye.indptr.astype(np.int32)), shape=eye.shape)  # fmt: skip


def _violation(pattern, normals, b, y) -> float:
    """The largest excess of a row over its right-hand side at y (0 if none)."""
    m = pattern.n_rows
    keep = pattern.rows < m
    values = np.zeros(m)
    np.add.at(values, pattern.rows[keep], normals * y[pattern.cols[keep]])
    excess = values - b
    return float(max(0.0, excess[np.isfinite(b)].max(initial=0.0)))


def _minimal_violation(A, b, p, bound):
    """s* = min over the box of the largest pair-row violation with the wall and obstacle
    rows kept (C3), by HiGHS; where those cannot be kept, of every row's. Returns (s*,
    whether only the pair rows gave it up). The rows: p pair rows, then the others."""
    from scipy.optimize import linprog

    m, dim = A.shape
    for pairs_only in (True, False):
        relaxed = np.zeros(m)
        relaxed[: p if pairs_only else m] = 1.0
        A_ub = sparse.hstack([A, -sparse.csc_array(relaxed[:, None])], format="csc")
        cost = np.zeros(dim + 1)
        cost[-1] = 1.0
        bounds = [(-u, u) for u in bound] + [(0.0, None)]
        out = linprog(cost, A_ub=A_ub, b_ub=b, bounds=bounds, method="highs")
        if out.status == 0:
            return float(out.x[-1]), pairs_only
    return float("inf"), False
