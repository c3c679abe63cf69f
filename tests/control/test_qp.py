"""The certified per-follower QP (62) against independent solvers and its own claims.

The judge (``qp_reference.judge``) recomputes the minimal violation with HiGHS, the
projection with daqp and the KKT conditions by non-negative least squares; it does not
trust the solver under test. 10^6 instances and more: ``benchmarks/qp_property.py``.
"""

import zlib

import numpy as np
import pytest

from safehull.control.qp import CERT_TOL, FAILED, OPTIMAL, RELAXED, solve_safety_qp
from safehull.control.qp_dual import make_workspace
from safehull.control.qp_enumerate import enumerate_projection
from safehull.control.qp_exact import minimal_violation, minimal_violation_by_cuts
from safehull.control.qp_warm import make_active_sets

pytest.importorskip("daqp")

from qp_reference import KINDS, judge, lp_min_violation, random_instance, unit_rows  # noqa: E402

BOX = 5.0 * np.ones(3)


def _solve(G, h, lo=-BOX, hi=BOX, y0=None, ws=None):
    ws = ws or make_workspace(max(1, len(h)))
    out = np.zeros(3)
    status, slack, fallback = solve_safety_qp(
        np.atleast_2d(np.asarray(G, float)),
        np.asarray(h, float),
        len(h),
        lo,
        hi,
        y0,
        out,
        ws,
        False,
        make_active_sets(1)[0],
    )
    return status, slack, fallback, out


def test_issue_minimal_case_nearly_opposite_rows():
    """The fast path ended at (1, -4.5e8, 0) claiming OPTIMAL; the certificate refuses it."""
    status, slack, fallback, out = _solve(
        [[1.0, 0.0, 0.0], [-1.0, 1e-6, 0.0]], [1.0, -1.01], y0=np.array([8.0, 8.0, 0.0])
    )
    # Unit rows: y1 <= 1 and y1 >= (1.01 + 1e-6 y2) / sqrt(1 + 1e-12); best at y2 = -5.
    n2 = np.sqrt(1.0 + 1e-12)
    s_star = (0.01 - 5e-6) / (1.0 + n2)
    assert status == RELAXED and fallback
    assert slack == pytest.approx(s_star, rel=1e-12)
    np.testing.assert_allclose(out, [1.0 + s_star, -5.0, 0.0], rtol=0, atol=1e-12)


@pytest.mark.parametrize("offset", [1e-6, 3e-6, 1e-5, 3e-5])
def test_line_of_three_middle_follower_offsets(offset):
    """The issue's run: the middle of three followers in a line, offsets 1e-6..3e-5 m."""
    G = [[1.0, 0.0, 0.0], [-1.0, offset, 0.0]]
    for h in ([1.0, -1.01], [1.0, -0.99], [0.2, -0.3]):
        y0 = np.array([8.0, 8.0, 0.0])
        status, slack, _, out = _solve(G, h, y0=y0)
        assert np.all(np.abs(out) <= 5.0)
        assert judge(np.array(G), np.array(h), -BOX, BOX, y0, status, slack, out) is None


@pytest.mark.parametrize("kind", KINDS)
def test_hostile_instances_judged_independently(kind):
    """500 instances of each kind (7 000 in all; benchmarks/qp_property.py judges 10^6 the
    same way) at scales 1e-8..1e8: zero wrong, every other one solved as for a follower
    whose last QP was infeasible (the LP first)."""
    rng = np.random.default_rng(zlib.crc32(kind.encode()))
    ws = make_workspace(12)
    out = np.zeros(3)
    memory = make_active_sets(1)[0]
    wrong = []
    statuses = set()
    for trial in range(500):
        G, h, lo, hi, y0 = random_instance(rng, kind)
        # The memory carried from instance to instance: the warm path tries an unrelated
        # set, which its certificate must refuse unless it is this instance's active set.
        status, slack, _ = solve_safety_qp(G, h, len(h), lo, hi, y0, out, ws, trial % 2 == 1,
                                           memory)  # fmt: skip
        statuses.add(status)
        why = judge(G, h, lo, hi, y0, status, slack, out.copy())
        if why:
            wrong.append((trial, why))
    assert not wrong, wrong[:5]
    assert FAILED not in statuses


def test_box_is_never_left_and_relaxed_rows_within_slack():
    rng = np.random.default_rng(5)
    ws = make_workspace(12)
    out = np.zeros(3)
    memory = make_active_sets(1)[0]
    for trial in range(3000):
        G, h, lo, hi, y0 = random_instance(rng, KINDS[trial % len(KINDS)])
        status, slack, _ = solve_safety_qp(G, h, len(h), lo, hi, y0, out, ws, trial % 3 == 0,
                                           memory)  # fmt: skip
        assert np.all(out >= lo) and np.all(out <= hi)  # exactly, by construction
        g, b = unit_rows(G, h)
        S = max(np.abs(lo).max(), np.abs(hi).max(), np.abs(y0).max())
        assert (g @ out - b).max() <= slack + CERT_TOL * S
        assert (status == RELAXED) == (slack > 0.0)


def test_minimal_violation_matches_highs():
    rng = np.random.default_rng(11)
    ws = make_workspace(12)
    for trial in range(2000):
        G, h, lo, hi, y0 = random_instance(rng, KINDS[trial % len(KINDS)])
        g, b = unit_rows(G, h)
        m = len(b)
        ws.rows[:m] = g
        ws.rhs[:m] = b
        ws.y0[:] = y0
        s = minimal_violation(ws, m, lo, hi)
        S = max(np.abs(lo).max(), np.abs(hi).max())
        assert s == pytest.approx(lp_min_violation(G, h, lo, hi), abs=1e-8 * S)
        # Its minimizer is in the box and attains s.
        assert np.all(ws.points[1, :3] >= lo) and np.all(ws.points[1, :3] <= hi)
        assert (g @ ws.points[1, :3] - b).max() == pytest.approx(s, abs=1e-12 * S)


def test_cutting_planes_give_the_full_enumerations_minimal_violation():
    """The cutting-plane enumeration from any seed (near the optimum, at a box corner, far
    outside) equals the full enumeration and HiGHS, and its minimizer attains it."""
    rng = np.random.default_rng(17)
    ws = make_workspace(12)
    rounds = []
    for trial in range(3000):
        G, h, lo, hi, y0 = random_instance(rng, KINDS[trial % len(KINDS)])
        g, b = unit_rows(G, h)
        m = len(b)
        S = max(np.abs(lo).max(), np.abs(hi).max())
        ws.rows[:m], ws.rhs[:m], ws.y0[:] = g, b, y0
        ws.y[:] = y0
        full = minimal_violation(ws, m, lo, hi)
        minimizer = ws.points[1, :3].copy()
        seed = [minimizer + rng.normal(size=3) * 1e-7 * S, lo.copy(), 10.0 * hi][trial % 3]
        ws.points[2, :3] = seed
        s = minimal_violation_by_cuts(ws, m, lo, hi, ws.points[2], 1e-14 * S)
        y = ws.points[1, :3]
        assert s == pytest.approx(full, abs=1e-12 * S)
        assert s == pytest.approx(lp_min_violation(G, h, lo, hi), abs=1e-8 * S)
        assert np.all(y >= lo) and np.all(y <= hi)
        assert (g @ y - b).max() == pytest.approx(s, abs=1e-12 * S)
        rounds.append(m)
    assert max(rounds) > 6  # the instances reach past the cut's own limit


def test_enumeration_equals_closed_form_projection_onto_a_halfspace():
    rng = np.random.default_rng(3)
    ws = make_workspace(1)
    for _ in range(200):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        y0 = rng.normal(size=3)
        b = n @ y0 - rng.uniform(0.01, 1.0)  # violated
        ws.rows[0], ws.rhs[0], ws.y0[:] = n, b, y0
        ws.rows[1:7] = np.vstack([[e, -e] for e in np.eye(3)]).reshape(6, 3)
        ws.rhs[1:7] = 1e3
        ws.points[1, :3][:] = y0 - (n @ y0 - b + 1.0) * n  # a feasible incumbent farther away
        enumerate_projection(
            ws,
            1,
            0.0,
            1e-12,
            float(np.sum((ws.points[1, :3] - y0) ** 2)),
            -1e3 * np.ones(3),
            1e3 * np.ones(3),
        )
        np.testing.assert_allclose(ws.points[1, :3], y0 - (n @ y0 - b) * n, atol=1e-12)


def test_unconstrained_minimum_returned_exactly():
    y0 = np.array([0.3, -0.2, 0.1])
    status, slack, fallback, out = _solve([[1.0, 0.0, 0.0]], [1.0], y0=y0)
    assert (status, slack, fallback) == (OPTIMAL, 0.0, False)
    np.testing.assert_array_equal(out, y0)


@pytest.mark.parametrize("bad", ["nan_row", "inf_rhs", "nan_y0"])
def test_non_finite_input_is_failed_not_a_number(bad):
    G = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    h = np.array([1.0, 1.0])
    y0 = np.array([2.0, 0.5, 9.0])
    if bad == "nan_row":
        G[1, 2] = np.nan
    elif bad == "inf_rhs":
        h[0] = np.inf
    else:
        y0[0] = np.nan
    status, slack, _, out = _solve(G, h, y0=y0)
    assert status == FAILED and slack == 0.0
    if bad != "nan_y0":
        np.testing.assert_array_equal(out, [2.0, 0.5, 5.0])  # y0 clipped to the box


def test_zero_row_with_negative_rhs_is_relaxed_by_exactly_its_violation():
    status, slack, _, out = _solve(
        [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], [-0.25, 1.0], y0=np.array([3.0, 0.0, 0.0])
    )
    assert status == RELAXED and slack == pytest.approx(0.25, abs=1e-15)
    np.testing.assert_allclose(out, [1.25, 0.0, 0.0], atol=1e-12)
