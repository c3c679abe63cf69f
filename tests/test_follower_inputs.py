"""What one follower's law reads (Algorithm 3.5): its command does not change when
everything it must not read is poisoned with NaN (other followers' observer states, the
estimates of followers that are not its graph neighbours, unheard leaders)."""

from __future__ import annotations

import numpy as np
import pytest

import safehull
from safehull.control.follower import follower_step, make_scratch


def _inputs(scenario, rng):
    n, m = scenario.n_followers, scenario.graph.n_leaders
    x = scenario.initial_position + rng.normal(scale=0.3, size=(n, 3))
    v = rng.normal(scale=0.5, size=(n, 3))
    vhat_bus = rng.normal(size=(n, 3))
    leader_p = rng.normal(scale=5.0, size=(m, 3))
    leader_q = rng.normal(size=(m, 3))
    eso = rng.normal(size=(n, 3, 3))
    vhat = vhat_bus.copy()
    return x, v, vhat_bus, leader_p, leader_q, eso, vhat


def _command(scenario, i, t, x, v, vhat_bus, leader_p, leader_q, eso, vhat):
    scratch = make_scratch(scenario.n_followers - 1 + len(scenario.barriers))
    u, u_bar = np.zeros(3), np.zeros(3)
    eso, vhat = eso.copy(), vhat.copy()
    status = follower_step(i, t, scenario.controller, x, v, vhat_bus, leader_p, leader_q, eso,
                           vhat, scratch, u, u_bar)  # fmt: skip
    return u, u_bar, eso[i], vhat[i], status


@pytest.mark.parametrize("name", ["paper-ecbf", "team-template", "obstacle-field"])
def test_poisoning_what_a_follower_must_not_read_changes_nothing(name):
    scenario = safehull.load_scenario(name)
    graph = scenario.graph
    rng = np.random.default_rng(7)
    for _ in range(20):
        inputs = _inputs(scenario, rng)
        x, v, vhat_bus, leader_p, leader_q, eso, vhat = inputs
        for i in range(scenario.n_followers):
            clean = _command(scenario, i, 3.0, *inputs)
            bad_eso, bad_vhat = eso.copy(), vhat.copy()
            bad_bus, bad_p, bad_q = vhat_bus.copy(), leader_p.copy(), leader_q.copy()
            others = [j for j in range(scenario.n_followers) if j != i]
            bad_eso[others] = np.nan
            bad_vhat[others] = np.nan
            unheard_followers = [j for j in others if graph.follower_adjacency[i, j] == 0.0]
            bad_bus[unheard_followers] = np.nan
            unheard = graph.leader_adjacency[i] == 0.0
            bad_p[unheard] = np.nan
            bad_q[unheard] = np.nan
            poisoned = _command(scenario, i, 3.0, x, v, bad_bus, bad_p, bad_q, bad_eso, bad_vhat)
            for a, b in zip(clean[:4], poisoned[:4], strict=True):
                np.testing.assert_array_equal(a, b)
            assert clean[4] == poisoned[4]
            assert np.all(np.isfinite(clean[0]))


def test_the_simulator_calls_the_same_law():
    """One control period of the compiled loop equals the law called by hand for each
    follower on the same snapshot (bit for bit)."""
    from safehull.engine import _setup, control_period

    scenario = safehull.load_scenario("team-template")
    setup = _setup(scenario)
    params, state, scratch = setup.params, setup.state, setup.scratch
    rng = np.random.default_rng(3)
    state.x[:] += rng.normal(scale=0.2, size=state.x.shape)
    state.v[:] = rng.normal(scale=0.5, size=state.v.shape)
    snapshot = (state.x.copy(), state.v.copy(), state.vhat.copy(), state.eso.copy())
    t = 2.0
    control_period(t, params, setup.leaders, state, scratch, False, scenario.vehicle or _dummy(),
                   0.0)  # fmt: skip
    p, q, r = (np.zeros((scenario.graph.n_leaders, 3)) for _ in range(3))
    from safehull.leaders import leaders_at

    leaders_at(setup.leaders, t, p, q, r)
    x, v, vhat, eso = snapshot
    for i in range(scenario.n_followers):
        u, u_bar, eso_i, vhat_i, _ = _command(scenario, i, t, x, v, vhat, p, q, eso, vhat)
        np.testing.assert_array_equal(state.u[i], u)
        np.testing.assert_array_equal(state.u_nominal[i], u_bar)
        np.testing.assert_array_equal(state.eso[i], eso_i)
        np.testing.assert_array_equal(state.vhat[i], vhat_i)


def _dummy():
    from safehull.plant.rigid_body import vehicle_params

    return vehicle_params(1.0, [1, 1, 1], [[1, 1], [1, -1], [-1, -1], [-1, 1]], [1, -1, 1, -1],
                          1.0, 0.01, 0.0, 10.0, 0.0, 1.0, 1.0, 1.0)  # fmt: skip
