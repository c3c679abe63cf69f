"""Artificial potential fields (control/apf.py, (APF1)-(APF3)): the push is minus the
gradient of the summed potential (central differences of a NumPy potential, independent of
the law's code), and the law's command is the nominal plus the push, clipped to the box."""

from __future__ import annotations

import numpy as np

import safehull
from safehull.control.apf import APF, apf_push, repulsion
from safehull.control.barriers import closest_point, static_barrier_table

GAIN, RANGE = 0.7, 2.0


def _potential_gap(gap):
    """U of (APF1), written from the docs."""
    return 0.5 * GAIN * (1.0 / gap - 1.0 / RANGE) ** 2 if 0.0 < gap < RANGE else 0.0


def _gaps(x, sensed, design):
    """The gap g of (APF1) to each sensed follower, wall and obstacle at position x."""
    gaps = [np.sqrt(design.metric @ (x - x_j) ** 2) - design.safe_distance for x_j in sensed]
    point, rate = np.zeros(3), np.zeros(3)
    for b in design.barriers:
        if int(b[0]) == 0:  # a half-space wall: the gap is c - n . x
            gaps.append(b[4] - b[1:4] @ x)
            continue
        closest_point(b, x, np.zeros(3), point, rate)
        gaps.append(np.sqrt(b[8:11] @ (x - point) ** 2) - b[7])
    return np.array(gaps)


def _total_potential(x, sensed, design):
    """Sum of (APF1) over the sensed followers, the walls and the obstacles at position x."""
    return sum(_potential_gap(g) for g in _gaps(x, sensed, design))


def test_the_push_is_minus_the_gradient_of_the_summed_potential():
    from test_follower_inputs import _design, _inbox, _random_tick

    scenario = safehull.load_scenario("paper-ecbf")
    metric = scenario.metric
    walls = [("half_space", np.array([1.0, 0.0, 0.0]), 2.0),
             ("segment", [-3.0, -6.0], [3.0, -6.0], 0.1)]  # fmt: skip
    obstacles = [("cylinder", np.array([-2.5, 1.0, 0.0]), 0.4),
                 ("sphere", np.array([0.0, 3.0, 1.5]), 0.3)]  # fmt: skip
    table = static_barrier_table(walls, obstacles, scenario.safe_distance, metric)
    design = _design(scenario.controller, 0)._replace(
        method=APF, apf_gain=GAIN, apf_range=RANGE, barriers=table
    )
    rng = np.random.default_rng(7)
    checked = pushed = 0
    for _ in range(600):
        x, v, vhat, p, q, eso = _random_tick(scenario, rng)
        x[0] = rng.uniform([-4.0, -4.0, -1.0], [1.5, 4.0, 3.0])
        offsets = rng.normal(size=(2, 3))
        offsets *= rng.uniform(2.0, 4.5, (2, 1)) / np.linalg.norm(offsets, axis=1, keepdims=True)
        x[1:] = x[0] + offsets  # near D_s and beyond, in range of the field or not
        if _gaps(x[0], x[1:], design).min() < 0.05:
            continue  # inside or at a keep-out: the field is floored there, not a gradient
        heard = _inbox(scenario, 0, x, v, vhat, p, q)
        out, point, rate = np.zeros(3), np.zeros(3), np.zeros(3)
        count = apf_push(design, x[0], v[0], heard, point, rate, out)
        eps = 1e-6
        gradient = np.array([
            (_total_potential(x[0] + eps * e, x[1:], design)
             - _total_potential(x[0] - eps * e, x[1:], design)) / (2 * eps)
            for e in np.eye(3)
        ])  # fmt: skip
        if np.linalg.norm(gradient) > 1e3:
            continue  # a gap near 0: the field is steep beyond what differences resolve
        checked += 1
        pushed += count > 0
        np.testing.assert_allclose(out, -gradient, rtol=1e-5, atol=1e-6)
    assert checked > 150 and pushed > 100


def test_the_repulsion_is_zero_beyond_its_range_and_grows_toward_the_gap():
    assert repulsion(RANGE, RANGE, GAIN) == 0.0 and repulsion(3.0, RANGE, GAIN) == 0.0
    gaps = np.linspace(0.05, RANGE - 1e-3, 50)
    values = np.array([repulsion(g, RANGE, GAIN) for g in gaps])
    assert np.all(np.diff(values) < 0.0) and values[-1] > 0.0
    assert np.isfinite(repulsion(-1.0, RANGE, GAIN))  # inside: floored, finite


def test_the_law_adds_the_push_to_the_nominal_command_and_clips_it_to_the_box():
    from test_follower_inputs import _design, _inbox, _law, _random_tick

    scenario = safehull.load_scenario("paper-ecbf")
    design = _design(scenario.controller, 0)._replace(method=APF, apf_gain=GAIN, apf_range=RANGE)
    rng = np.random.default_rng(11)
    clipped = 0
    for _ in range(100):
        x, v, vhat, p, q, eso = _random_tick(scenario, rng)
        x[1] = x[0] + rng.normal(scale=1.5, size=3)
        heard = _inbox(scenario, 0, x, v, vhat, p, q)
        u, u_bar, _, _, outcome = _law(scenario, 0, 0.0, scenario.control_dt, x, v, heard,
                                       eso[0], vhat[0], design)  # fmt: skip
        push, point, rate = np.zeros(3), np.zeros(3), np.zeros(3)
        apf_push(design, x[0], v[0], heard, point, rate, push)
        shift = design.gravity if design.input_form == 0 else np.zeros(3)
        expected = np.clip(u_bar + shift + push, -design.alpha, design.alpha) - shift
        np.testing.assert_allclose(u, expected, rtol=1e-12, atol=1e-12)
        clipped += bool(np.any(np.abs(u_bar + shift + push) > design.alpha))
        assert outcome[0] == 0 and outcome[2] == 0.0  # no QP: OPTIMAL, no slack
    assert clipped > 0
