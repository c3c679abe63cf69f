"""The exact per-follower QP (62) against quadprog, and its KKT conditions."""

import numpy as np
import pytest

quadprog = pytest.importorskip("quadprog")

from scipy.optimize import linprog  # noqa: E402

from safehull.control.qp import (  # noqa: E402
    OPTIMAL,
    RELAXED,
    make_workspace,
    solve_safety_qp,
)

MAX_ROWS = 30


def _quadprog_projection(G, h, lo, hi, y0):
    C = np.vstack([-G, -np.eye(3), np.eye(3)])
    b = np.concatenate([-h, -hi, lo])
    return quadprog.solve_qp(np.eye(3), y0.copy(), C.T.copy(), b)[0]


def min_violation(G, h, lo, hi):
    """HiGHS (scipy's linprog): min over the box of max_c (G_c y - h_c), unit normals.

    Negative when the rows are strictly feasible, zero when feasible only on a face or a
    single point (degenerate), positive when infeasible.
    """
    m = G.shape[0]
    lp = linprog(
        np.r_[0.0, 0.0, 0.0, 1.0],
        A_ub=np.hstack([G, -np.ones((m, 1))]),
        b_ub=h,
        bounds=[*zip(lo, hi, strict=True), (None, None)],
        method="highs",
    )
    assert lp.status == 0
    return float(lp.x[3])


def random_instance(rng, kind):
    m = int(rng.integers(0, MAX_ROWS + 1))
    G = rng.normal(size=(m, 3))
    h = rng.normal(size=m) * rng.uniform(0.1, 4.0)
    lo = -rng.uniform(0.3, 6.0, 3)
    hi = rng.uniform(0.3, 6.0, 3)
    y0 = rng.normal(size=3) * rng.uniform(0.5, 10.0)
    if m >= 4:
        if kind == "parallel":  # same normal, different offsets, and scaled copies
            G[1] = G[0] * rng.uniform(0.1, 10.0)
            G[2] = G[0]
            h[2] = h[0] + rng.uniform(-1, 1)
        elif kind == "opposite":  # a slab, sometimes empty
            G[1] = -G[0] * rng.uniform(0.5, 2.0)
        elif kind == "redundant":  # rows implied by others, exact duplicates
            G[1], h[1] = G[0], h[0]
            G[2], h[2] = 2.0 * G[0], 2.0 * h[0] + 1.0
        elif kind == "vertex":  # many rows through one point (degenerate vertex)
            point = rng.normal(size=3)
            h[:] = G @ point
        elif kind == "near-parallel":
            G[1] = G[0] + 1e-9 * rng.normal(size=3)
            h[1] = h[0] + 1e-9
        elif kind == "box-aligned":
            G[0] = [1.0, 0.0, 0.0]
            h[0] = hi[0]
            G[1] = [0.0, -1.0, 0.0]
            h[1] = -lo[1] + 1.0
    if kind == "feasible":  # shift rows so that a random box point satisfies them
        point = rng.uniform(lo, hi)
        h = np.maximum(h, G @ point + 1e-3)
    return G, h, lo, hi, y0


def check_kkt(ws, n_rows, dim, tol=1e-9):
    """Stationarity, primal and dual feasibility, complementarity of the last solve."""
    y = ws.y[:dim]
    y0 = ws.y0[:dim]
    rows = ws.rows[:n_rows, :dim]
    rhs = ws.rhs[:n_rows]
    lam = ws.all_mult[:n_rows]
    scale = 1.0 + np.abs(y0).max() + np.abs(rhs).max() + np.abs(lam).max()
    residual = rows @ y - rhs
    assert np.all(lam >= -tol)
    assert np.all(residual <= tol * scale)
    np.testing.assert_allclose(y - y0 + rows.T @ lam, 0.0, atol=tol * scale)
    assert np.abs(lam * residual).max(initial=0.0) <= tol * scale


KINDS = [
    "plain",
    "feasible",
    "parallel",
    "opposite",
    "redundant",
    "vertex",
    "near-parallel",
    "box-aligned",
]


def test_against_quadprog_and_kkt():
    rng = np.random.default_rng(20261214)
    ws = make_workspace(MAX_ROWS)
    out = np.zeros(3)
    counts = {"optimal": 0, "relaxed": 0, "degenerate": 0}
    for trial in range(12000):
        kind = KINDS[trial % len(KINDS)]
        G, h, lo, hi, y0 = random_instance(rng, kind)
        m = G.shape[0]
        status, slack = solve_safety_qp(G, h, m, lo, hi, y0, out, ws)
        box_tol = 1e-11 * (1 + np.abs(out).max())
        assert np.all(out >= lo - box_tol) and np.all(out <= hi + box_tol)  # box always kept
        check_kkt(ws, m + 6, 3)  # of the (possibly relaxed) projection it finished with
        norms = np.linalg.norm(G, axis=1)
        unit_g, unit_h = G / norms[:, None], h / norms
        violation = (unit_g @ out - unit_h).max(initial=-np.inf)
        tol = 1e-6 * (1 + np.abs(y0).max())
        try:
            expected = _quadprog_projection(unit_g, unit_h, lo, hi, y0)
        except ValueError:
            expected = None
        s_star = None if expected is not None else min_violation(unit_g, unit_h, lo, hi)
        if expected is None and s_star <= 1e-9:
            # Feasible only on a lower-dimensional set (e.g. one vertex): quadprog's own
            # tolerance rejects it; either answer is right if it is what it claims.
            counts["degenerate"] += 1
            assert violation <= slack + 1e-9
            continue
        if expected is not None:
            counts["optimal"] += 1
            if status == RELAXED:  # only right on a degenerate problem
                assert min_violation(unit_g, unit_h, lo, hi) >= -1e-9, (trial, kind)
                continue
            assert status == OPTIMAL and slack == 0.0
            np.testing.assert_allclose(out, expected, atol=tol, err_msg=f"trial {trial} ({kind})")
            continue
        counts["relaxed"] += 1
        assert status == RELAXED, (trial, kind)
        assert slack == pytest.approx(s_star, abs=1e-7 * (1 + s_star))
        assert violation <= slack + 1e-9 * (1 + slack)
        # At s* the relaxed set is degenerate (often a single point) and quadprog needs a
        # small shift d of the rows to accept it; the distance to y0 then moves by at most
        # sum(lambda) d / distance (first-order sensitivity of the optimum).
        for shift in (1e-12, 1e-11, 1e-10, 1e-9, 1e-8):
            try:
                ref = _quadprog_projection(unit_g, unit_h + slack + shift * (1 + slack), lo, hi, y0)
                break
            except ValueError:
                continue
        dist = np.linalg.norm(out - y0)
        bound = tol + ws.all_mult[:m].sum() * shift * (1 + slack) / max(dist, 1e-9)
        assert abs(dist - np.linalg.norm(ref - y0)) <= bound, (trial, kind)
    assert counts["optimal"] > 3000 and counts["relaxed"] > 1000  # both paths exercised


def test_unconstrained_minimum_returned_exactly():
    ws = make_workspace(4)
    out = np.zeros(3)
    G = np.array([[1.0, 0.0, 0.0]])
    y0 = np.array([0.3, -0.2, 0.1])
    status, _ = solve_safety_qp(G, np.array([1.0]), 1, -np.ones(3), np.ones(3), y0, out, ws)
    assert status == OPTIMAL
    np.testing.assert_array_equal(out, y0)


def test_projection_onto_one_halfspace_closed_form():
    ws = make_workspace(4)
    out = np.zeros(3)
    rng = np.random.default_rng(3)
    for _ in range(200):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        y0 = rng.normal(size=3)
        b = n @ y0 - rng.uniform(0.01, 1.0)  # violated
        solve_safety_qp(
            n[None, :], np.array([b]), 1, -1e3 * np.ones(3), 1e3 * np.ones(3), y0, out, ws
        )
        np.testing.assert_allclose(out, y0 - (n @ y0 - b) * n, atol=1e-12)
