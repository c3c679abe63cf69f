"""Rows on stale messages (control/staleness.py): when each follower of a pair meets its own
row, built on the other's message advanced by its age and lowered by the margin, the
pair's true condition (59) holds, for the largest error the age allows (judged by HiGHS:
the worst command each row lets through); without the margin it does not."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from safehull.control.braking import braking_row, pair_deceleration
from safehull.control.ecbf import downwash_metric, ecbf_row
from safehull.control.staleness import (
    advance_message,
    message_error_bounds,
    stale_braking_margin,
    stale_pair_margin,
)

GAIN_H, GAIN_HDOT, SAFE = 4.0, 4.0, 2.0
BRAKING_GAIN = 2.0
METRIC = downwash_metric(1.5)


def _row(x_i, v_i, x_j, v_j, drag_i, drag_j, share, term, hat_i):
    """(A, rhs) of follower i's unnormalized row A y_i <= rhs."""
    row = np.zeros(4)
    norm = ecbf_row(x_i, v_i, x_j, v_j, drag_i, drag_j, METRIC, SAFE, GAIN_H, GAIN_HDOT, share,
                    term, hat_i, row)  # fmt: skip
    return row[:3] * norm, row[3] * norm


def _worst(normal, row_a, row_b, alpha):
    """max normal . y over {y in the box, row_a . y <= row_b} (None if empty)."""
    lp = linprog(-normal, A_ub=row_a[None, :], b_ub=[row_b], bounds=[(-alpha, alpha)] * 3,
                 method="highs")  # fmt: skip
    return None if lp.status != 0 else -lp.fun


def _stale_view(rng, x, v, alpha, drag, age, bound):
    """A message sent ``age`` ago from which the true (x, v) is reached at the largest
    acceleration the bounds allow: (x_message, v_message, the advanced position, e_x, e_v)."""
    push = np.sqrt(3.0) * alpha + bound
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    # Solve backwards: v = v_m + a age, x = x_m + v_m age + a age^2 / 2, |a| = A(|v_m|).
    v_m = v.copy()
    for _ in range(50):  # A depends on |v_m|: a fixed point
        accel = push + drag.max() * (np.linalg.norm(v_m) + push * age)
        v_m = v - accel * age * direction
    x_m = x - v_m * age - 0.5 * accel * age**2 * direction
    predicted = np.zeros(3)
    advance_message(x_m, v_m, age, predicted)
    e_x, e_v = message_error_bounds(alpha, drag, v_m, age, bound, 0.0)
    return v_m, predicted, e_x, e_v


@pytest.mark.parametrize("mode", ["worst_case", "estimate"])
def test_each_follower_meeting_its_stale_row_keeps_the_true_pair_condition(mode):
    rng = np.random.default_rng(5)
    bound = 0.5
    broken_without_margin = checked = 0
    for _ in range(400):
        x_i, x_j = rng.normal(scale=2.5, size=(2, 3))
        v_i, v_j = rng.normal(scale=1.5, size=(2, 3))
        alpha_i, alpha_j = rng.uniform(2.0, 8.0, 2)
        drag_i, drag_j = rng.uniform(0.0, 0.4, (2, 3))
        age_i, age_j = rng.uniform(0.0, 0.25, 2)  # of what i holds of j, and j of i
        hat_i, hat_j = (rng.normal(scale=0.3, size=(2, 3)) if mode == "estimate"
                        else np.zeros((2, 3)))  # fmt: skip
        term = 0.1 if mode == "estimate" else bound
        share_i = alpha_i / (alpha_i + alpha_j)
        share_j = 1.0 - share_i
        vj_m, xj_hat, ex_i, ev_i = _stale_view(rng, x_j, v_j, alpha_j, drag_j, age_i, bound)
        vi_m, xi_hat, ex_j, ev_j = _stale_view(rng, x_i, v_i, alpha_i, drag_i, age_j, bound)
        a_i, r_i = _row(x_i, v_i, xj_hat, vj_m, drag_i, drag_j, share_i, term, hat_i)
        a_j, r_j = _row(x_j, v_j, xi_hat, vi_m, drag_j, drag_i, share_j, term, hat_j)
        m_i = stale_pair_margin(x_i, v_i, xj_hat, vj_m, drag_i, drag_j, METRIC, GAIN_H,
                                GAIN_HDOT, share_i, term, hat_i, alpha_i, ex_i, ev_i)  # fmt: skip
        m_j = stale_pair_margin(x_j, v_j, xi_hat, vi_m, drag_j, drag_i, METRIC, GAIN_H,
                                GAIN_HDOT, share_j, term, hat_j, alpha_j, ex_j, ev_j)  # fmt: skip
        # The true pair condition: A (y_i + hat_i) + A_ji (y_j + hat_j) <= the true rows' sum.
        A, true_i = _row(x_i, v_i, x_j, v_j, drag_i, drag_j, share_i, term, hat_i)
        _, true_j = _row(x_j, v_j, x_i, v_i, drag_j, drag_i, share_j, term, hat_j)
        allowed = true_i + true_j + A @ hat_i - A @ hat_j
        worst_i = _worst(A, a_i, r_i - m_i, alpha_i)
        worst_j = _worst(-A, a_j, r_j - m_j, alpha_j)
        if worst_i is None or worst_j is None:
            continue  # a row the box cannot meet: the QP relaxes it (another guarantee)
        checked += 1
        reached = worst_i + A @ hat_i + worst_j - A @ hat_j
        assert reached <= allowed + 1e-9 * (1.0 + abs(allowed))
        plain_i, plain_j = _worst(A, a_i, r_i, alpha_i), _worst(-A, a_j, r_j, alpha_j)
        if plain_i + A @ hat_i + plain_j - A @ hat_j > allowed + 1e-9 * (1.0 + abs(allowed)):
            broken_without_margin += 1
    assert checked > 200
    assert broken_without_margin > 0.2 * checked  # the margin is what holds it


def test_a_fresh_message_needs_no_margin():
    v = np.array([1.0, -2.0, 0.5])
    assert message_error_bounds(4.0, np.full(3, 0.3), v, 0.0, 0.5, 0.0) == (0.0, 0.0)
    x = np.zeros(3)
    assert (
        stale_pair_margin(
            x,
            v,
            np.ones(3),
            -v,
            np.full(3, 0.3),
            np.full(3, 0.3),
            METRIC,
            GAIN_H,
            GAIN_HDOT,
            0.5,
            0.5,
            np.zeros(3),
            4.0,
            0.0,
            0.0,
        )
        == 0.0
    )


def _law_on_stale_messages(seed, **design_changes):
    """One tick of paper-ecbf's follower 0 whose messages of the others are 0.05-0.3 s old:
    (scenario, design, x, v, ages, scratch with its rows)."""
    from test_follower_inputs import _design, _inbox, _random_tick

    import safehull
    from safehull.control.deadlock import ESCAPE_WIDTH
    from safehull.control.follower import compiled_follower_law, make_scratch
    from safehull.control.qp_warm import make_active_sets

    scenario = safehull.load_scenario("paper-ecbf")
    n = scenario.n_followers
    design = _design(scenario.controller, 0)._replace(**design_changes)
    x, v, vhat, p, q, eso = _random_tick(scenario, np.random.default_rng(seed))
    heard = _inbox(scenario, 0, x, v, vhat, p, q)
    ages = np.linspace(0.05, 0.3, n - 1)
    heard.sensed_age[: n - 1] = ages
    scratch = make_scratch(n - 1)
    compiled_follower_law(0.0, scenario.control_dt, design, x[0].copy(), v[0].copy(), heard,
                          eso[0].copy(), vhat[0].copy(), np.zeros(ESCAPE_WIDTH), False,
                          make_active_sets(1)[0], scratch, np.zeros(3), np.zeros(3))  # fmt: skip
    return scenario, design, x, v, ages, scratch


@pytest.mark.parametrize("mode", ["as_received", "advanced", "robust"])
def test_the_law_builds_each_row_on_the_message_its_mode_says(mode):
    """comms.stale_rows reaches the law: each sensed follower's row is the ECBF row on the
    message as received, advanced by its age, or advanced and lowered by the margin."""
    from safehull.control.staleness import STALE_ROWS

    scenario, design, x, v, ages, scratch = _law_on_stale_messages(2, stale_rows=STALE_ROWS[mode])
    n = scenario.n_followers
    d = design
    for r, j in enumerate(range(1, n)):  # every other follower is sensed, in order
        x_j = x[j] + (0.0 if mode == "as_received" else ages[r]) * v[j]
        share = d.alpha / (d.alpha + scenario.alpha[j])
        expected = np.zeros(4)
        norm = ecbf_row(x[0], v[0], x_j, v[j], d.drag, scenario.drag[j], d.metric,
                        d.safe_distance, d.gain_h, d.gain_hdot, share, d.disturbance_bound,
                        np.zeros(3), expected)  # fmt: skip
        if mode == "robust":
            e_x, e_v = message_error_bounds(scenario.alpha[j], scenario.drag[j], v[j], ages[r],
                                            d.disturbance_bound, 0.0)  # fmt: skip
            expected[3] -= stale_pair_margin(
                x[0], v[0], x_j, v[j], d.drag, scenario.drag[j], d.metric, d.gain_h,
                d.gain_hdot, share, d.disturbance_bound, np.zeros(3), d.alpha, e_x, e_v,
            ) / norm  # fmt: skip
        np.testing.assert_allclose(scratch.rows[r], expected, rtol=1e-13, atol=1e-13)
        assert scratch.source[r] == r


def _braking(x_i, v_i, x_j, v_j, drag_i, drag_j, beta_i, beta_j, term, hat_i):
    """(A, rhs) of follower i's unnormalized braking row A y_i <= rhs (B4)."""
    row = np.zeros(4)
    norm = braking_row(x_i, v_i, x_j, v_j, drag_i, drag_j, METRIC, SAFE, beta_i, beta_j,
                       BRAKING_GAIN, term, hat_i, row)  # fmt: skip
    return row[:3] * norm, row[3] * norm


@pytest.mark.parametrize("mode", ["worst_case", "estimate"])
def test_each_follower_meeting_its_stale_braking_row_keeps_its_true_row(mode):
    """(B8): any command in the box that meets follower i's braking row on the advanced
    message lowered by the margin meets its row on the true states (so the pair's (B2)
    holds when both do), for the largest error the age allows; without the margin it
    does not. Judged by HiGHS: the worst command the robust row lets through."""
    rng = np.random.default_rng(8)
    bound = 0.5
    broken_without_margin = checked = 0
    for _ in range(500):
        x_i = rng.normal(scale=2.5, size=3)
        x_j = x_i + rng.normal(size=3) * rng.uniform(1.0, 3.0)  # near and beyond D_s
        v_i, v_j = rng.normal(scale=1.5, size=(2, 3))
        alpha_i, alpha_j = rng.uniform(2.0, 8.0, 2)
        drag_i, drag_j = rng.uniform(0.0, 0.4, (2, 3))
        age = rng.uniform(0.0, 0.25)
        hat_i = rng.normal(scale=0.3, size=3) if mode == "estimate" else np.zeros(3)
        term = 0.1 if mode == "estimate" else bound
        beta_i, beta_j = (pair_deceleration(a, np.zeros(3), False, METRIC, 0.8, bound)
                          for a in (alpha_i, alpha_j))  # fmt: skip
        vj_m, xj_hat, e_x, e_v = _stale_view(rng, x_j, v_j, alpha_j, drag_j, age, bound)
        a_hat, r_hat = _braking(x_i, v_i, xj_hat, vj_m, drag_i, drag_j, beta_i, beta_j, term,
                                hat_i)  # fmt: skip
        margin = stale_braking_margin(x_i, v_i, xj_hat, vj_m, drag_i, drag_j, METRIC, SAFE,
                                      beta_i, beta_j, BRAKING_GAIN, term, hat_i, alpha_i, e_x,
                                      e_v)  # fmt: skip
        assert margin >= 0.0
        a_true, r_true = _braking(x_i, v_i, x_j, v_j, drag_i, drag_j, beta_i, beta_j, term,
                                  hat_i)  # fmt: skip
        worst = _worst(a_true, a_hat, r_hat - margin, alpha_i)
        if worst is None:
            continue  # the box cannot meet the robust row: the QP relaxes it
        checked += 1
        assert worst <= r_true + 1e-9 * (1.0 + abs(r_true))
        plain = _worst(a_true, a_hat, r_hat, alpha_i)
        if plain is not None and plain > r_true + 1e-9 * (1.0 + abs(r_true)):
            broken_without_margin += 1
    assert checked > 200
    assert broken_without_margin > 0.2 * checked  # the margin is what holds it
    fresh = stale_braking_margin(x_i, v_i, xj_hat, vj_m, drag_i, drag_j, METRIC, SAFE, beta_i,
                                 beta_j, BRAKING_GAIN, term, hat_i, alpha_i, 0.0, 0.0)  # fmt: skip
    assert fresh == 0.0


@pytest.mark.parametrize("mode", ["as_received", "advanced", "robust"])
def test_the_law_builds_each_braking_row_on_the_message_its_mode_says(mode):
    """The braking method's pair rows (B4) on the message as received, advanced by its
    age, or advanced and lowered by (B8)'s margin."""
    from safehull.control.braking import BRAKING
    from safehull.control.ecbf import ACCELERATION
    from safehull.control.staleness import STALE_ROWS

    scenario, d, x, v, ages, scratch = _law_on_stale_messages(
        3, stale_rows=STALE_ROWS[mode], method=BRAKING, braking_buffer=0.05
    )
    n = scenario.n_followers
    literal = d.input_form != ACCELERATION
    g = float(np.linalg.norm(d.gravity)) if literal else 0.0
    beta_i = pair_deceleration(d.alpha, d.gravity, literal, d.metric, d.braking_fraction,
                               d.disturbance_bound)  # fmt: skip
    checked = 0
    for r, j in enumerate(range(1, n)):
        if np.sum(d.metric * (x[0] - x[j]) ** 2) > d.sensing_radius**2:
            continue  # outside the sensing radius: no row (and the rows shift up)
        x_j = x[j] + (0.0 if mode == "as_received" else ages[r]) * v[j]
        beta_j = pair_deceleration(scenario.alpha[j], d.gravity, literal, d.metric,
                                   d.braking_fraction, d.disturbance_bound)  # fmt: skip
        expected = np.zeros(4)
        distance = d.safe_distance + d.braking_buffer
        norm = braking_row(x[0], v[0], x_j, v[j], d.drag, scenario.drag[j], d.metric, distance,
                           beta_i, beta_j, d.braking_gain, d.disturbance_bound, np.zeros(3),
                           expected)  # fmt: skip
        if mode == "robust":
            e_x, e_v = message_error_bounds(scenario.alpha[j], scenario.drag[j], v[j], ages[r],
                                            d.disturbance_bound, g)  # fmt: skip
            margin = stale_braking_margin(x[0], v[0], x_j, v[j], d.drag, scenario.drag[j],
                                          d.metric, distance, beta_i, beta_j, d.braking_gain,
                                          d.disturbance_bound, np.zeros(3), d.alpha, e_x,
                                          e_v)  # fmt: skip
            assert margin > 0.0
            expected[3] -= margin / norm
        np.testing.assert_allclose(scratch.rows[checked], expected, rtol=1e-13, atol=1e-13)
        assert scratch.source[checked] == r
        checked += 1
    assert checked > 0
