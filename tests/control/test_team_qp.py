"""The centralized filter's rows and QP (control.central, control.team_qp), (C1)-(C3):

- a pair's whole row is the sum of the two shares the followers keep in the paper's split
  (60), so every decentralized answer is feasible for the team's QP and the team's optimum
  is never farther from the nominal commands;
- the team QP's answer is the exact optimum (an independent dense QP solver, KKT);
- an infeasible team QP gives up the least uniform violation of the pair rows, with the
  boxes (and walls) kept, and says who gave it up.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_follower_inputs import _random_tick, _team_tick  # noqa: E402

import safehull
from safehull.control.central import central_pair_row
from safehull.control.ecbf import ecbf_row
from safehull.control.follower import make_scratch
from safehull.control.qp import OPTIMAL, RELAXED
from safehull.control.team import all_others, make_team_rows, team_rows
from safehull.control.team_qp import TeamQP


def test_the_whole_pair_row_is_the_sum_of_the_two_shares(rng):
    metric = np.array([1.0, 1.0, 0.25])
    for _ in range(200):
        x_i, x_j, v_i, v_j = rng.normal(scale=2.0, size=(4, 3))
        drag_i, drag_j = rng.uniform(0.0, 0.5, size=(2, 3))
        hat_i, hat_j = rng.normal(scale=0.3, size=(2, 3))
        alpha_i, alpha_j = rng.uniform(0.5, 3.0, size=2)
        term = rng.uniform(0.0, 0.4)
        share_i = alpha_i / (alpha_i + alpha_j)
        row_i, row_j, whole = np.zeros(4), np.zeros(4), np.zeros(4)
        n_i = ecbf_row(x_i, v_i, x_j, v_j, drag_i, drag_j, metric, 0.8, 2.0, 3.0, share_i,
                       term, hat_i, row_i)  # fmt: skip
        n_j = ecbf_row(x_j, v_j, x_i, v_i, drag_j, drag_i, metric, 0.8, 2.0, 3.0,
                       1.0 - share_i, term, hat_j, row_j)  # fmt: skip
        n = central_pair_row(x_i, v_i, x_j, v_j, drag_i, drag_j, metric, 0.8, 2.0, 3.0, term,
                             term, hat_i - hat_j, whole)  # fmt: skip
        assert n == pytest.approx(n_i) and n == pytest.approx(n_j)
        # the two rows A y_i <= r_i and -A y_j <= r_j add up to A (y_i - y_j) <= r_i + r_j
        np.testing.assert_allclose(row_i[:3], whole[:3], atol=1e-12)
        np.testing.assert_allclose(row_j[:3], -whole[:3], atol=1e-12)
        assert whole[3] * n == pytest.approx((row_i[3] * n_i + row_j[3] * n_j), abs=1e-9)


def _team_rows(scenario, t, x, v, eso, y0):
    team = scenario.controller
    n = scenario.n_followers
    ptr, index = all_others(n)
    rows = make_team_rows(n, len(index), len(scenario.barriers))
    team_rows(t, team, x, v, eso, ptr, index, make_scratch(n - 1 + len(scenario.barriers)),
              rows)  # fmt: skip
    rows.nominal[:] = y0
    return rows


def _matrix(rows, n):
    """The rows of (C2) as a dense matrix, built here from the rows' own fields."""
    p, s = rows.counts[:2]
    A = np.zeros((p + s, 3 * n))
    for r in range(p):
        i, j = rows.pair[r]
        A[r, 3 * i : 3 * i + 3] = rows.pair_rows[r, :3]
        A[r, 3 * j : 3 * j + 3] = -rows.pair_rows[r, :3]
    for r in range(s):
        o = rows.owner[r]
        A[p + r, 3 * o : 3 * o + 3] = rows.static_rows[r, :3]
    b = np.concatenate([rows.pair_rows[:p, 3], rows.static_rows[:s, 3]])
    return A, b


def _dense_qp(A, b, y0, bound):
    """The same QP by quadprog's dual active-set method (Goldfarb-Idnani)."""
    import quadprog

    dim = y0.size
    C = np.vstack([-A, np.eye(dim), -np.eye(dim)]).T
    d = np.concatenate([-b, -bound, -bound])
    return quadprog.solve_qp(np.eye(dim), y0, C, d, 0)[0]


@pytest.mark.parametrize("name", ["paper-ecbf", "obstacle-field", "swap-6"])
def test_the_team_qp_is_optimal_and_never_farther_than_the_split(name):
    """On random ticks of the shipped scenarios: the decentralized commands (the paper's
    split, followers whose own QP was feasible) meet every row of the team's QP; the
    team's answer meets them too, is the dense solver's optimum, and is never farther from
    the nominal commands than the split's."""
    base = safehull.load_scenario(name, {"safety.method": "ecbf"})  # swap-6's is "braking"
    central = safehull.load_scenario(name, {"safety.method": "centralized"})
    n = base.n_followers
    g = base.controller.gravity
    bound = np.repeat(base.controller.alpha, 3)
    rng = np.random.default_rng(11)
    compared = 0
    for _ in range(12):
        x, v, vhat, p, q, eso = _random_tick(base, rng)
        x = base.initial_position + 0.3 * (x - base.initial_position)
        u, u_bar, _, _, report, _ = _team_tick(base, 3.0, base.control_dt, x, v, vhat, p, q, eso)
        y0, y_split = u_bar + g, u + g
        rows = _team_rows(central, 3.0, x, v, eso, y0)
        A, b = _matrix(rows, n)
        if (report.status == OPTIMAL).all():
            assert (A @ y_split.ravel() - b).max(initial=0.0) < 1e-7
        solution = TeamQP(n).solve(rows)
        if (solution.status != OPTIMAL).any():
            continue
        y = solution.y.ravel()
        assert (A @ y - b).max(initial=0.0) < 1e-6 and np.abs(y).max() <= bound.max()
        np.testing.assert_allclose(y, _dense_qp(A, b, y0.ravel(), bound), atol=1e-5)
        if (report.status == OPTIMAL).all():
            assert np.sum((y - y0.ravel()) ** 2) <= np.sum((y_split - y0) ** 2) + 1e-6
            compared += 1
    assert compared >= 3


def test_an_infeasible_team_qp_gives_up_the_least_uniform_violation():
    """Three followers in a row on x, each adjacent pair's row asking y_i,x - y_j,x <= -6
    with boxes of 1 m/s^2: the pair rows give up s* = 5 (by hand), the boxes are kept, the
    followers in those rows say so, and a fourth with no row keeps its nominal command."""
    n = 4
    rows = make_team_rows(n, 8, 0)
    e = np.array([1.0, 0.0, 0.0])
    # n . (y_i - y_j) <= -6 with n = e: y_i,x - y_j,x <= -6 for (0, 1) and (1, 2)
    for r, (i, j) in enumerate([(0, 1), (1, 2)]):
        rows.pair[r] = i, j
        rows.pair_rows[r, :3], rows.pair_rows[r, 3] = e, -6.0
    rows.counts[:] = 2, 0, 0
    rows.bound[:] = 1.0
    rows.nominal[:] = [[0.0, 0.2, 0.0], [0.0, 0.0, 0.0], [0.0, -0.2, 0.0], [0.3, 0.3, 0.3]]
    solution = TeamQP(n).solve(rows)
    assert list(solution.status) == [RELAXED, RELAXED, RELAXED, OPTIMAL]
    # By hand: with y_0x = -1 and y_2x = 1 (the boxes' ends) the two rows need
    # s >= 5 - y_1x and s >= 5 + y_1x: s* = 5 at y_1x = 0, and only there.
    assert solution.slack[:3] == pytest.approx([5.0, 5.0, 5.0], abs=1e-6)
    y = solution.y
    np.testing.assert_allclose(y[:3, 0], [-1.0, 0.0, 1.0], atol=1e-5)
    np.testing.assert_allclose(y[:3, 1:], rows.nominal[:3, 1:], atol=1e-6)  # untouched axes
    np.testing.assert_allclose(y[3], rows.nominal[3], atol=1e-6)
    assert np.abs(y).max() <= 1.0


def test_a_scenario_asking_the_impossible_of_the_centralized_filter_is_refused():
    from safehull.config.errors import ScenarioError

    cases = (({"comms.delay_s": 0.05}, "safety.method"), ({"comms.loss": 0.1}, "safety.method"),
             ({"plant": "rotorpy"}, "safety.method"))  # fmt: skip
    for overrides, key in cases:
        with pytest.raises(ScenarioError) as err:
            safehull.load_scenario("swap-6", {"safety.method": "centralized", **overrides})
        assert key in str(err.value)
