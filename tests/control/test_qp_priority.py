"""The order of what an infeasible safety QP gives up (control/qp_priority.py): the walls
and obstacles are kept while the box allows them, the pair rows relaxed by the smallest
uniform slack (against HiGHS), and the command is the projection onto what is left
(against daqp); and the follower law uses it."""

from __future__ import annotations

import numpy as np
from qp_reference import daqp_projection, lp_min_violation, unit_rows
from scipy.optimize import linprog

from safehull.control.qp_dual import make_workspace
from safehull.control.qp_priority import relax_pairs_first


def _pair_slack_with_statics_hard(g, b, first_static, lo, hi):
    """HiGHS: min s over the box, pair rows g y - s <= b, static rows g y <= b."""
    m = g.shape[0]
    column = np.where(np.arange(m) < first_static, -1.0, 0.0)[:, None]
    lp = linprog(np.r_[0.0, 0.0, 0.0, 1.0], A_ub=np.hstack([g, column]), b_ub=b,
                 bounds=[*zip(lo, hi, strict=True), (0.0, None)], method="highs")  # fmt: skip
    return None if lp.status != 0 else float(lp.x[3])


def _instance(rng):
    """A follower between static rows that the box can meet and pair rows that contradict
    them (or each other)."""
    alpha = rng.uniform(2, 8)
    lo, hi = -np.full(3, alpha), np.full(3, alpha)
    n_pairs, n_static = rng.integers(1, 7), rng.integers(1, 4)
    G = rng.normal(size=(n_pairs + n_static, 3)) * rng.uniform(0.2, 5.0, (n_pairs + n_static, 1))
    h = np.empty(n_pairs + n_static)
    norms = np.linalg.norm(G, axis=1)
    h[:n_pairs] = rng.uniform(-3 * alpha, 0.5 * alpha, n_pairs) * norms[:n_pairs]
    h[n_pairs:] = rng.uniform(-0.5 * alpha, alpha, n_static) * norms[n_pairs:]
    y0 = rng.uniform(-1.5 * alpha, 1.5 * alpha, 3)
    return G, h, int(n_pairs), lo, hi, y0


def test_statics_kept_pairs_relaxed_by_the_least_slack_and_the_command_projected():
    rng = np.random.default_rng(7)
    ws = make_workspace(16)
    counts = {"kept": 0, "statics infeasible": 0}
    for _ in range(1500):
        G, h, first_static, lo, hi, y0 = _instance(rng)
        if lp_min_violation(G, h, lo, hi) <= 1e-9:
            continue  # feasible: not the case this answers
        out = np.zeros(3)
        kept, slack = relax_pairs_first(G, h, len(h), first_static, lo, hi, y0, out, ws)
        g, b = unit_rows(G, h)
        expected = _pair_slack_with_statics_hard(g, b, first_static, lo, hi)
        if expected is None:  # the static rows contradict the box
            assert not kept
            counts["statics infeasible"] += 1
            continue
        assert kept
        scale = max(np.abs(lo).max(), np.abs(y0).max())
        assert abs(slack - expected) <= 1e-5 * max(expected, 1e-3) + 1e-8 * scale
        assert np.all(out >= lo) and np.all(out <= hi)
        assert np.all(g[first_static:] @ out <= b[first_static:] + 1e-8 * scale)
        assert np.all(g[:first_static] @ out <= b[:first_static] + slack + 1e-8 * scale)
        shifted = b + np.where(np.arange(len(b)) < first_static, slack, 0.0)
        reference = daqp_projection(g, shifted, lo, hi, y0)
        if reference is not None:
            np.testing.assert_allclose(out, reference, atol=1e-5 * scale)
        counts["kept"] += 1
    assert counts["kept"] > 300 and counts["statics infeasible"] > 10, counts
