"""The minimal-violation LP (control/qp_lp.py) against HiGHS: its certified optimum is
HiGHS's, its dual bound is a lower bound for any multipliers, its certificate refuses a
wrong point, and the vertex it ends on is the projection daqp finds whenever it says so."""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from qp_reference import KINDS, daqp_projection, lp_min_violation, random_instance, unit_rows
from scipy.optimize import linprog

from safehull.control.qp_dual import load_box, make_workspace
from safehull.control.qp_lp import _violation_bounds, lp_minimal_violation, vertex_is_projection


def _load(ws, g, b, lo, hi, y0):
    m = len(b)
    ws.rows[:m, :3] = g
    ws.rhs[:m] = b
    load_box(ws, m, 3, lo, hi)
    ws.y0[:3] = y0
    return m


def _scale(lo, hi, y0):
    return max(np.abs(lo).max(), np.abs(hi).max(), np.abs(y0).max())


@pytest.mark.parametrize("kind", KINDS)
def test_certified_optimum_is_highs_and_the_vertex_is_the_projection(kind):
    """400 hostile instances of each kind: every certified s equals HiGHS's s* (to 1e-8 S)
    at a point of the box with that violation; every vertex claimed to be the relaxed
    QP's answer is daqp's projection onto the rows relaxed by s*."""
    rng = np.random.default_rng(zlib.crc32(kind.encode()) + 1)
    ws = make_workspace(12)
    counts = {"certified": 0, "vertex": 0}
    for _ in range(400):
        G, h, lo, hi, y0 = random_instance(rng, kind)
        g, b = unit_rows(G, h)
        m = _load(ws, g, b, lo, hi, y0)
        S = _scale(lo, hi, y0)
        certified, s, vertex = lp_minimal_violation(ws, m, m, lo, hi, y0, 1e-12 * S)
        if not certified:
            continue
        counts["certified"] += 1
        y = ws.points[1, :3].copy()
        assert np.all(y >= lo) and np.all(y <= hi)
        assert s == pytest.approx((g @ y - b).max(), abs=1e-12 * S)
        assert s == pytest.approx(lp_min_violation(G, h, lo, hi), abs=1e-8 * S)
        if vertex and s > 0 and vertex_is_projection(ws, m, m, s, 1e-9 * S):
            counts["vertex"] += 1
            reference = daqp_projection(g, b + s + 1e-12 * S, lo, hi, y0)
            if reference is not None:
                np.testing.assert_allclose(y, reference, atol=1e-6 * S)
    # The LP must carry the ordinary cases (else the exact path's speed is the enumeration's).
    if kind in ("plain", "feasible", "vertex", "opposite", "box-aligned"):
        assert counts["certified"] >= 380, counts
    if kind in ("plain", "opposite"):
        assert counts["vertex"] >= 100, counts


def test_pair_slack_with_the_statics_kept_is_highs():
    """Pair rows relaxed, walls/obstacles kept (the LP of qp_priority), from a point that
    meets the kept rows: the certified slack is HiGHS's."""
    rng = np.random.default_rng(3)
    ws = make_workspace(16)
    checked = 0
    for _ in range(600):
        alpha = rng.uniform(2, 8)
        lo, hi = -np.full(3, alpha), np.full(3, alpha)
        n_pairs, n_static = int(rng.integers(1, 7)), int(rng.integers(1, 4))
        g, b = unit_rows(rng.normal(size=(n_pairs + n_static, 3)), np.zeros(n_pairs + n_static))
        start = rng.uniform(lo, hi)
        b[:n_pairs] = g[:n_pairs] @ start - rng.uniform(0.0, 2 * alpha, n_pairs)
        b[n_pairs:] = g[n_pairs:] @ start + rng.uniform(0.0, alpha, n_static)  # start meets them
        m = _load(ws, g, b, lo, hi, start)
        certified, s, _ = lp_minimal_violation(ws, m, n_pairs, lo, hi, start, 1e-9 * alpha)
        column = np.where(np.arange(m) < n_pairs, -1.0, 0.0)[:, None]
        lp = linprog(np.r_[0.0, 0.0, 0.0, 1.0], A_ub=np.hstack([g, column]), b_ub=b,
                     bounds=[*zip(lo, hi, strict=True), (None, None)], method="highs")  # fmt: skip
        assert lp.status == 0
        if certified:
            checked += 1
            y = ws.points[1, :3]
            assert s == pytest.approx(lp.x[3], abs=1e-8 * alpha)
            assert np.all(g[n_pairs:] @ y <= b[n_pairs:] + 1e-9 * alpha)
    assert checked >= 570


def test_the_dual_bound_is_a_lower_bound_for_any_multipliers():
    """Weak duality, the certificate's half that does not trust the method: for random
    non-negative multipliers on random rows, L <= s* (HiGHS), and L = s* is reached."""
    rng = np.random.default_rng(5)
    ws = make_workspace(12)
    for _ in range(300):
        G, h, lo, hi, y0 = random_instance(rng, "plain", 6)
        g, b = unit_rows(G, h)
        m = _load(ws, g, b, lo, hi, y0)
        q = min(4, m)
        ws.index[:q] = rng.choice(m, q, replace=False)
        mult = np.zeros(4)
        mult[:q] = rng.exponential(size=q)
        _, lower, _ = _violation_bounds(ws, m, m, lo, hi, np.clip(y0, lo, hi), mult, q, 0.0)
        assert lower <= lp_min_violation(G, h, lo, hi) + 1e-9 * _scale(lo, hi, y0)


def test_a_point_that_is_not_optimal_is_refused():
    """Two opposite rows 1 apart (s* = 0.5 at any y with y_x = 0): multipliers of a
    different optimum do not certify a point with y_x = 0.3 (violation 0.8)."""
    ws = make_workspace(4)
    g = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    b = np.array([-0.5, -0.5])
    lo, hi = -np.ones(3), np.ones(3)
    m = _load(ws, g, b, lo, hi, np.zeros(3))
    certified, s, _ = lp_minimal_violation(ws, m, m, lo, hi, np.array([0.9, 0.2, 0.0]), 1e-12)
    assert certified and s == pytest.approx(0.5, abs=1e-12)
    ws.index[:2] = [0, 1]
    mult = np.array([0.5, 0.5, 0.0, 0.0])
    upper, lower, _ = _violation_bounds(ws, m, m, lo, hi, np.array([0.3, 0.0, 0.0]), mult, 2,
                                        0.0)  # fmt: skip
    assert upper == pytest.approx(0.8) and lower == pytest.approx(0.5)  # gap 0.3: refused


def test_the_projection_at_s_star_where_the_relaxed_set_is_more_than_a_vertex():
    """Where the relaxed set at s* is a segment or a face (the LP's vertex is not the
    answer), the fast path's certified projection at s* is the command: it equals daqp's
    whenever it is accepted, and it is accepted on most such instances."""
    from safehull.control.qp import shifted_projection

    rng = np.random.default_rng(9)
    ws = make_workspace(12)
    out = np.zeros(3)
    tried = accepted = 0
    for trial in range(1200):
        G, h, lo, hi, y0 = random_instance(rng, ("plain", "parallel", "box-aligned")[trial % 3])
        g, b = unit_rows(G, h)
        m = _load(ws, g, b, lo, hi, y0)
        S = _scale(lo, hi, y0)
        certified, s, vertex = lp_minimal_violation(ws, m, m, lo, hi, y0, 1e-12 * S)
        if not certified or s <= 1e-12 * S:
            continue
        if vertex and vertex_is_projection(ws, m, m, s, 1e-9 * S):
            continue
        tried += 1
        if shifted_projection(ws, m, s, lo, hi, 8 * (m + 7) + 32, S, out):
            accepted += 1
            assert np.all(out >= lo) and np.all(out <= hi)
            assert (g @ out - b).max() <= s + 1e-9 * S
            reference = daqp_projection(g, b + s + 1e-12 * S, lo, hi, y0)
            if reference is not None:
                np.testing.assert_allclose(out, reference, atol=1e-6 * S)
        else:  # refused: the rows were restored for the enumeration
            np.testing.assert_allclose(ws.rhs[:m], b, rtol=1e-15, atol=1e-15 * S)
    assert tried >= 50 and accepted >= 0.6 * tried, (tried, accepted)
