"""The team's QP (C1)-(C3) of :mod:`safehull.control.central`, solved by Clarabel.

Clarabel (Goulart & Chen 2024, an interior-point method on the sparse KKT system; CVXPY's
default) was chosen by measurement against OSQP (ADMM, warm-started, its pattern kept and
updated, polished), on the team QPs of the jammed lattice (benchmarks/bench_central.py):
at N = 100 Clarabel solves each period's QP cold in a median 5.9 ms with no row violated,
OSQP warm needed 4.3 ms at the median but 444 ms at the p99 (over 1 000 ADMM iterations a
period where many rows bind) and cold 28 ms, and left rows violated by 1e-4 at 1e-7
tolerances. Every answer is checked here, not trusted: a solution counts as OPTIMAL only
if every row and the box hold within ``tolerance``; otherwise (or where the rows are
infeasible) the least uniform violation s* of the pair rows is found by an LP (HiGHS),
with the walls, obstacles and boxes kept where they can be, and the QP is solved again
with the pair rows moved out by s* (C3).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
from scipy import sparse

from safehull.control.qp import FAILED, OPTIMAL, RELAXED


def _solved_statuses():
    import clarabel

    return (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)


#: A row counts as met within this times (1 + the largest |y0| or bound), m/s^2.
TOLERANCE = 1e-6


class TeamSolution(NamedTuple):
    """Each follower's filtered command and outcome of one team QP."""

    y: np.ndarray  # (N, 3) filtered commands on the box's variable y, m/s^2
    status: np.ndarray  # (N,) int64: OPTIMAL, RELAXED (a row of its gave up s*), FAILED
    slack: np.ndarray  # (N,) s* where RELAXED, else 0, m/s^2
    rows: np.ndarray  # (N,) int64: the rows that involve the follower


class TeamQP:
    """Clarabel on (C1)-(C2) for n followers.

    The QP's pattern (where each row's entries sit) is kept while the pair list (every
    pair of sensing candidates) and the wall rows' owners stay. Rows out of the radius (an
    infinite right-hand side) are left out of what the solver sees; each period is solved
    cold (an interior-point method gains little from a warm start). ``stats`` counts the
    solves, relaxed and failed periods, the pattern's builds and the solver's iterations;
    ``solve_times`` holds each period's time in :meth:`solve`, s.
    """

    def __init__(self, n: int):
        self.n = n
        self._pattern: _Pattern | None = None
        self.stats = {"solves": 0, "patterns": 0, "relaxed": 0, "iterations": 0, "failed": 0}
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
            self.stats["patterns"] += 1
        pattern = self._pattern
        scale = 1.0 + max(float(np.abs(y0).max()), float(bound.max()))
        tol = TOLERANCE * scale
        if _violation(pattern, normals, b, clipped) <= 0.0:
            # The box's projection meets every row: it is the optimum (and the solver,
            # asked, would only approximate it).
            return TeamSolution(clipped.reshape(n, 3), status, slack, count)
        y = self._qp(pattern, normals, b, y0, bound)
        if y is not None and _violation(pattern, normals, b, y) <= tol:
            return TeamSolution(y.reshape(n, 3), status, slack, count)
        # (C3): the least uniform violation of the pair rows (then of every row).
        self.stats["relaxed"] += 1
        A = pattern.matrix(normals)
        kept = np.nonzero(active)[0]
        s_star, pairs_only = _minimal_violation(A[kept], b[kept], int(active[:p].sum()), bound)
        lifted = b.copy()
        lifted[: p if pairs_only else p + s] += s_star + tol
        y = self._qp(pattern, normals, lifted, y0, bound)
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

    def _qp(self, pattern, normals, b, y0, bound):
        """Clarabel on min ||y - y0||^2 / 2, rows <= b (the finite ones), |y| <= bound;
        None where it did not solve."""
        import clarabel

        G, h = pattern.inequalities(normals, b, bound)
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        # The defaults (1e-8) leave the answer ~1e-5 from the optimum on a team QP with
        # bound boxes (measured against a dense active-set solver): tighter, a few more
        # iterations.
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-11
        solver = clarabel.DefaultSolver(_identity(y0.size), -y0, G, h,
                                        [clarabel.NonnegativeConeT(h.size)], settings)  # fmt: skip
        solution = solver.solve()
        self.stats["solves"] += 1
        self.stats["iterations"] += int(solution.iterations)
        x = np.asarray(solution.x)
        if solution.status not in _solved_statuses() or not np.isfinite(x).all():
            return None  # solved or almost: both checked by the caller
        return np.clip(x, -bound, bound)


class _Pattern:
    """Where the entries of (C2)'s rows sit on y (3N) for one pair list and wall-row
    owners: a pair row's normal on y_i and its negative on y_j, a wall row's on y_owner
    (the order of the normals :meth:`TeamQP._solve` lays out)."""

    def __init__(self, n, pair, owner):
        self.pair, self.owner = pair.copy(), owner.copy()
        p, s = pair.shape[0], owner.shape[0]
        k = np.arange(3)
        self.rows = np.concatenate([np.repeat(np.arange(p), 6), np.repeat(p + np.arange(s), 3)])
        self.cols = np.concatenate([
            np.hstack([3 * pair[:, :1] + k, 3 * pair[:, 1:] + k]).ravel(),
            (3 * owner[:, None] + k).ravel(),
        ])  # fmt: skip
        self.n_rows, self.dim = p + s, 3 * n

    def matches(self, pair, owner) -> bool:
        return np.array_equal(self.pair, pair) and np.array_equal(self.owner, owner)

    def inequalities(self, normals, b, bound):
        """G y <= h for the solver (CSC): the rows with a finite right-hand side, then the
        box as y <= bound and -y <= bound."""
        finite = np.isfinite(b)
        kept = int(finite.sum())
        renumber = np.cumsum(finite) - 1
        keep = finite[self.rows]
        dim = self.dim
        box = np.arange(dim)
        r = np.concatenate([renumber[self.rows[keep]], kept + box, kept + dim + box])
        c = np.concatenate([self.cols[keep], box, box])
        d = np.concatenate([normals[keep], np.ones(dim), -np.ones(dim)])
        G = sparse.csc_matrix((d, (r, c)), shape=(kept + 2 * dim, dim))
        return G, np.concatenate([b[finite], bound, bound])

    def matrix(self, normals):
        """The rows alone (no box) as a CSR matrix on y."""
        return sparse.csr_array((normals, (self.rows, self.cols)), shape=(self.n_rows, self.dim))


def _identity(size):
    eye = sparse.identity(size, format="csc")
    return sparse.csc_matrix((eye.data, eye.indices.astype(np.int32),
                              eye.indptr.astype(np.int32)), shape=eye.shape)  # fmt: skip


def _violation(pattern, normals, b, y) -> float:
    """The largest excess of a row over its right-hand side at y (0 if none)."""
    values = np.zeros(pattern.n_rows)
    np.add.at(values, pattern.rows, normals * y[pattern.cols])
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
