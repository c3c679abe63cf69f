"""The safety QP's warm path (control/qp_warm.py): the last period's active set re-solved
first changes nothing in what is returned (the same bits as the cold path), it is taken
where the set repeats or alternates, and a wrong, stale or hostile memory is refused."""

import zlib

import numpy as np
import pytest

from safehull.control.qp import CERT_TOL, FAILED, OPTIMAL, solve_safety_qp
from safehull.control.qp_dual import make_workspace
from safehull.control.qp_warm import (
    ALTERNATING,
    LAST,
    NO_SET,
    OTHER,
    make_active_sets,
    slot_to_try,
    try_set,
)

pytest.importorskip("daqp")

from qp_reference import KINDS, judge, random_instance  # noqa: E402


def _solve(G, h, lo, hi, y0, ws, memory, jammed=False):
    out = np.zeros(3)
    status, slack, fallback = solve_safety_qp(G, h, len(h), lo, hi, y0, out, ws, jammed, memory)
    return status, slack, out


def _warm_answers(G, h, lo, hi, y0, ws, memory, first_only=False):
    """Whether the warm path's tries (the first only, with ``first_only``) find a set they
    certify, and its answer; the memory is left as it is."""
    S = max(np.abs(lo).max(), np.abs(hi).max(), np.abs(y0).max(), 1e-300)
    out = np.zeros(3)
    for attempt in (0,) if first_only else (0, 1):
        slot = slot_to_try(memory, attempt)
        if try_set(G, h, len(h), lo, hi, y0, out, ws, memory.copy(), slot, CERT_TOL * S):
            return True, out
    return False, out


@pytest.mark.parametrize("kind", KINDS)
def test_the_remembered_set_gives_the_cold_answer_bit_for_bit(kind):
    """Every instance solved cold, then again with the set it left: the warm path answers
    (on every instance whose cold answer is the fast path's) with the same bits, and the
    answer passes the independent judge."""
    rng = np.random.default_rng(zlib.crc32(b"warm" + kind.encode()))
    ws = make_workspace(12)
    warm_taken = fast = 0
    for _ in range(400):
        G, h, lo, hi, y0 = random_instance(rng, kind)
        memory = make_active_sets(1)[0]
        status, slack, cold = _solve(G, h, lo, hi, y0, ws, memory)
        assert judge(G, h, lo, hi, y0, status, slack, cold.copy()) is None
        if memory[LAST] == NO_SET:
            continue  # not the fast path's answer (relaxed, or its set refused): no set
        fast += 1
        answered, warm = _warm_answers(G, h, lo, hi, y0, ws, memory)
        assert answered, (G, h, lo, hi, y0, memory)
        warm_taken += 1
        np.testing.assert_array_equal(warm, cold)
        status2, _, again = _solve(G, h, lo, hi, y0, ws, memory)
        assert status2 == OPTIMAL
        np.testing.assert_array_equal(again, cold)
    assert fast == warm_taken
    if kind in ("plain", "feasible", "box-aligned"):
        assert fast > 100  # the fast path answers most of these


def _set_in(memory, slot):
    q = memory[slot]
    return None if q < 0 else tuple(memory[slot + 1 : slot + 1 + q])


def test_slowly_changing_problems_same_bits_with_and_without_memory():
    """A follower's rows drifting from period to period (neighbours moving, its nominal
    command turning): the commands with the memory carried equal, bit for bit, those of a
    fresh memory every period; wherever this period's set is one of the two remembered,
    the warm path answers, and that is most periods."""
    rng = np.random.default_rng(7)
    ws = make_workspace(8)
    repeated = fast = 0
    for _trial in range(20):
        G = rng.normal(size=(5, 3))
        h = rng.normal(size=5)
        drift_G, drift_h = rng.normal(size=(5, 3)) * 1e-3, rng.normal(size=5) * 1e-3
        lo, hi = -4.0 * np.ones(3), 4.0 * np.ones(3)
        y0 = rng.normal(size=3) * 3.0
        carried = make_active_sets(1)[0]
        for k in range(300):
            Gk, hk = G + k * drift_G, h + k * drift_h
            yk = y0 + 0.5 * np.array([np.cos(0.01 * k), np.sin(0.01 * k), 0.0])
            remembered = {_set_in(carried, LAST), _set_in(carried, OTHER)}
            answered, _ = _warm_answers(Gk, hk, lo, hi, yk, ws, carried)
            st_carried, _, out_carried = _solve(Gk, hk, lo, hi, yk, ws, carried)
            fresh = make_active_sets(1)[0]
            st_fresh, _, out_fresh = _solve(Gk, hk, lo, hi, yk, ws, fresh)
            assert st_carried == st_fresh
            np.testing.assert_array_equal(out_carried, out_fresh)
            own = _set_in(fresh, LAST)
            if own is not None:
                fast += 1
                if own in remembered:
                    repeated += 1
                    assert answered, (k, own, remembered)
    assert repeated >= 0.8 * fast > 1000  # the set changes only where a row comes or goes


def test_two_alternating_sets_are_both_remembered():
    """A nominal command that flips between two values every period (the paper's sgn in
    the FTO): after the first two periods every period's first try is its own set."""
    ws = make_workspace(4)
    G = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    h = np.array([1.0, 1.0])
    lo, hi = -5.0 * np.ones(3), 5.0 * np.ones(3)
    y_a, y_b = np.array([2.0, 0.0, 0.0]), np.array([0.0, 2.0, 0.0])  # sets {0} and {1}
    memory = make_active_sets(1)[0]
    for k in range(10):
        y0 = y_a if k % 2 == 0 else y_b
        if k >= 2:
            answered, out = _warm_answers(G, h, lo, hi, y0, ws, memory, first_only=True)
            assert answered, k
        status, _, out = _solve(G, h, lo, hi, y0, ws, memory)
        assert status == OPTIMAL
        expected = [1.0, 0.0, 0.0] if k % 2 == 0 else [0.0, 1.0, 0.0]
        np.testing.assert_array_equal(out, expected)
        assert memory[LAST] == 1 and memory[LAST + 1] == k % 2
        if k >= 1:
            assert memory[ALTERNATING] == 1 and memory[OTHER + 1] == (k + 1) % 2


def test_a_steady_set_is_tried_first():
    ws = make_workspace(4)
    G, h = np.array([[1.0, 0.0, 0.0]]), np.array([1.0])
    lo, hi = -5.0 * np.ones(3), 5.0 * np.ones(3)
    memory = make_active_sets(1)[0]
    for _ in range(3):
        _solve(G, h, lo, hi, np.array([2.0, 0.5, 0.0]), ws, memory)
    assert memory[ALTERNATING] == 0 and slot_to_try(memory, 0) == LAST


@pytest.mark.parametrize("kind", KINDS)
def test_hostile_memories_are_refused_or_right(kind):
    """Memories of random codes (safety rows past this period's count, box rows, codes
    that name no row, more than three rows, dependent rows, sets that are not the
    instance's): every answer passes the judge, with the cold path's status and, where
    optimal, its command (to the certificate's tolerance: another certified set may
    answer)."""
    rng = np.random.default_rng(zlib.crc32(b"hostile" + kind.encode()))
    ws = make_workspace(12)
    for _ in range(300):
        G, h, lo, hi, y0 = random_instance(rng, kind)
        memory = make_active_sets(1)[0]
        for slot in (LAST, OTHER):
            q = int(rng.integers(-1, 6))  # 4, 5: more rows than R^3 can hold active
            memory[slot] = q
            memory[slot + 1 : slot + 4] = rng.integers(-9, len(h) + 3, 3)
        memory[ALTERNATING] = int(rng.integers(0, 2))
        status, slack, out = _solve(G, h, lo, hi, y0, ws, memory.copy())
        assert judge(G, h, lo, hi, y0, status, slack, out.copy()) is None
        cold_status, _, cold = _solve(G, h, lo, hi, y0, ws, make_active_sets(1)[0])
        assert status == cold_status
        if status == OPTIMAL:
            S = max(np.abs(lo).max(), np.abs(hi).max(), np.abs(y0).max())
            np.testing.assert_allclose(out, cold, rtol=0, atol=1e-7 * S)


@pytest.mark.parametrize("poison", ["h", "G", "y0", "lo", "hi"])
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_a_non_finite_input_is_failed_even_with_a_good_memory(poison, value):
    """The memory holds the exact set of the clean instance; one non-finite number in the
    rows, the nominal command or the box must still give FAILED (the cold path's verdict),
    never a certified-looking OPTIMAL."""
    G = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    h = np.array([1.0, 1.0])
    lo, hi = -5.0 * np.ones(3), 5.0 * np.ones(3)
    y0 = np.array([2.0, 0.0, 0.0])
    ws = make_workspace(4)
    memory = make_active_sets(1)[0]
    assert _solve(G, h, lo, hi, y0, ws, memory)[0] == OPTIMAL and memory[LAST] == 1
    args = {"G": G.copy(), "h": h.copy(), "y0": y0.copy(), "lo": lo.copy(), "hi": hi.copy()}
    target = args[poison]
    target.flat[1 if poison in ("G", "h") else 0] = value
    status, _, out = _solve(args["G"], args["h"], args["lo"], args["hi"], args["y0"], ws, memory)
    assert status == FAILED


def test_the_jammed_path_does_not_read_the_memory():
    """A follower whose last QP was infeasible starts with the LP: a remembered set that
    would certify is not tried (the order of the paths is the documented one)."""
    G = np.array([[1.0, 0.0, 0.0]])
    h = np.array([1.0])
    lo, hi = -5.0 * np.ones(3), 5.0 * np.ones(3)
    y0 = np.array([2.0, 0.0, 0.0])
    ws = make_workspace(4)
    memory = make_active_sets(1)[0]
    _solve(G, h, lo, hi, y0, ws, memory)
    before = memory.copy()
    status, _, out = _solve(G, h, lo, hi, y0, ws, memory, jammed=True)
    assert status == OPTIMAL
    np.testing.assert_array_equal(out, [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(memory, before)
