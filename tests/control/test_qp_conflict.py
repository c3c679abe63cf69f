"""Why a safety QP is infeasible (control/qp_conflict.py): the subset of rows and box faces
it names contradicts itself and is irreducible (judged by HiGHS), has at most Helly's four
members, prefers the rows to the box and a wall to a follower, and is empty when the QP
is feasible."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

from safehull.control.qp_conflict import (
    BOX_FACES,
    MAX_CONFLICT,
    conflicting_rows,
    static_rows_feasible,
)
from safehull.control.qp_dual import make_workspace
from safehull.sim.counters import CONFLICT_SLOTS


def _constraints(G, h, lo, hi):
    """Unit rows, then the box faces +x, -x, +y, -y, +z, -z, as A y <= b."""
    norms = np.linalg.norm(G, axis=1)
    A = [G / norms[:, None]]
    b = [h / norms]
    for axis in range(3):
        e = np.zeros(3)
        e[axis] = 1.0
        A.append(np.array([e, -e]))
        b.append(np.array([hi[axis], -lo[axis]]))
    return np.vstack(A), np.concatenate(b)


def _min_violation(A, b):
    """HiGHS: min over y of max_c (A_c y - b_c) (negative: strictly feasible)."""
    if A.shape[0] == 0:
        return -np.inf
    lp = linprog(np.r_[0.0, 0.0, 0.0, 1.0], A_ub=np.hstack([A, -np.ones((len(b), 1))]), b_ub=b,
                 bounds=[(None, None)] * 3 + [(-1e3, None)], method="highs")  # fmt: skip
    assert lp.status == 0
    return float(lp.x[3])


def _conflict(G, h, lo, hi):
    m = len(h)
    keep = np.zeros(m + BOX_FACES, dtype=bool)
    size = conflicting_rows(G, h, m, lo, hi, keep, make_workspace(max(m, 1)))
    return size, keep


def test_the_named_set_is_infeasible_and_irreducible_against_highs():
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(1000):
        m = int(rng.integers(1, 10))
        G = rng.normal(size=(m, 3))
        h = rng.normal(size=m) * rng.uniform(0.5, 6.0)
        alpha = rng.uniform(1.0, 6.0)
        lo, hi = -np.full(3, alpha), np.full(3, alpha)
        A, b = _constraints(G, h, lo, hi)
        whole = _min_violation(A, b)
        if abs(whole) < 1e-6:
            continue  # on the boundary: either answer is right
        size, keep = _conflict(G, h, lo, hi)
        if whole < 0.0:
            assert size == 0 and not keep.any()
            continue
        checked += 1
        assert size == keep.sum() and 1 <= size <= MAX_CONFLICT
        assert _min_violation(A[keep], b[keep]) > 0.0
        for c in np.flatnonzero(keep):
            rest = keep.copy()
            rest[c] = False
            assert _min_violation(A[rest], b[rest]) <= 1e-9, "a member could be dropped"
    assert checked > 150


def test_rows_that_contradict_each_other_are_named_without_the_box():
    G = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    h = np.array([-1.0, -1.0, 0.0])  # y_x <= -1 and y_x >= 1
    size, keep = _conflict(G, h, -np.full(3, 5.0), np.full(3, 5.0))
    assert size == 2 and keep[:3].tolist() == [True, True, False] and not keep[3:].any()


def test_a_wall_and_the_box_are_named_before_a_follower():
    # A pair row (row 0: y_x >= 5) and a wall row (row 1: y_x >= 6) each contradict the
    # box's +x face (y_x <= 4): the wall is named, the follower is not.
    G = np.array([[-1.0, 0.0, 0.0], [-2.0, 0.0, 0.0]])
    h = np.array([-5.0, -12.0])
    lo, hi = -np.full(3, 4.0), np.full(3, 4.0)
    size, keep = _conflict(G, h, lo, hi)
    assert size == 2 and keep.tolist() == [False, True, True, False, False, False, False, False]
    ws, mark = make_workspace(2), np.zeros(2 + BOX_FACES, dtype=bool)
    assert not static_rows_feasible(G, h, 2, 1, lo, hi, mark, ws)
    assert static_rows_feasible(G, h, 2, 2, lo, hi, mark, ws)  # no static row: the box alone


def test_an_event_has_room_for_every_member_helly_allows():
    assert CONFLICT_SLOTS == MAX_CONFLICT == 3 + 1
