"""The follower law as a unit (Algorithm 3.5): what it reads, and that the simulator calls
exactly it.

- Called by hand for each follower, with its design and inbox built here from the graph's
  adjacency (not from the team tick's neighbour lists), it gives the team tick's
  commands, observer states and statuses bit for bit.
- Its command does not change when everything it must not read is NaN: other followers'
  observer states, the estimates of followers that are not its graph neighbours, unheard
  leaders, the true disturbance.
- The tick's dt is an input: off the cached period the ESO is discretized afresh.
"""

from __future__ import annotations

import numpy as np
import pytest

import safehull
from safehull.control.deadlock import ESCAPE_WIDTH, make_escape
from safehull.control.eso import eso_discretization
from safehull.control.follower import FollowerDesign, compiled_follower_law, make_scratch
from safehull.control.messages import LEADERS, NEIGHBOURS, SENSED, make_heard
from safehull.control.qp_warm import make_active_sets
from safehull.control.team import PER_FOLLOWER, all_others, make_report, team_tick
from safehull.sim.counters import C_FOLLOWER_TICKS


def _design(team, i) -> FollowerDesign:
    """Follower i's design, picked by field name from the team's arrays."""
    return FollowerDesign(
        **{
            name: (getattr(team, name)[i] if name in PER_FOLLOWER else getattr(team, name))
            for name in FollowerDesign._fields
        }
    )


def test_the_compiled_design_view_picks_every_field_by_name():
    from safehull.control.team import follower_design

    team = safehull.load_scenario("obstacle-field").controller
    for i in (0, 3):
        compiled, by_name = follower_design(team, i), _design(team, i)
        for name, a, b in zip(FollowerDesign._fields, compiled, by_name, strict=True):
            np.testing.assert_array_equal(a, b, err_msg=name)


def _inbox(scenario, i, x, v, vhat_bus, leader_p, leader_q):
    """Follower i's messages, from the dense adjacency."""
    graph, team = scenario.graph, scenario.controller
    n, m = scenario.n_followers, graph.n_leaders
    heard = make_heard(n, m, n)
    nb = [j for j in range(n) if graph.follower_adjacency[i, j] != 0.0]
    ld = [j for j in range(m) if graph.leader_adjacency[i, j] != 0.0]
    others = [j for j in range(n) if j != i]
    heard.counts[:] = [len(nb), len(ld), len(others)]
    heard.neighbour_x[: len(nb)] = x[nb]
    heard.neighbour_v[: len(nb)] = v[nb]
    heard.neighbour_vhat[: len(nb)] = vhat_bus[nb]
    heard.neighbour_weight[: len(nb)] = graph.follower_adjacency[i, nb]
    heard.leader_p[: len(ld)] = leader_p[ld]
    heard.leader_q[: len(ld)] = leader_q[ld]
    heard.leader_weight[: len(ld)] = graph.leader_adjacency[i, ld]
    heard.sensed_x[: len(others)] = x[others]
    heard.sensed_v[: len(others)] = v[others]
    heard.sensed_drag[: len(others)] = team.drag[others]
    heard.sensed_alpha[: len(others)] = team.alpha[others]
    return heard


def _law(scenario, i, t, dt, x, v, heard, eso_i, vhat_i, design=None):
    design = design or _design(scenario.controller, i)
    scratch = make_scratch(scenario.n_followers - 1 + len(scenario.barriers))
    u, u_bar = np.zeros(3), np.zeros(3)
    eso_i, vhat_i = eso_i.copy(), vhat_i.copy()
    outcome = compiled_follower_law(t, dt, design, x[i].copy(), v[i].copy(), heard, eso_i,
                                    vhat_i, np.zeros(ESCAPE_WIDTH), False, make_active_sets(1)[0],
                                    scratch, u,
                                    u_bar)  # fmt: skip
    return u, u_bar, eso_i, vhat_i, outcome


def _random_tick(scenario, rng):
    n, m = scenario.n_followers, scenario.graph.n_leaders
    x = scenario.initial_position + rng.normal(scale=0.3, size=(n, 3))
    v = rng.normal(scale=0.5, size=(n, 3))
    vhat = rng.normal(size=(n, 3))
    leader_p = rng.normal(scale=5.0, size=(m, 3))
    leader_q = rng.normal(size=(m, 3))
    eso = rng.normal(size=(n, 3, 3))
    return x, v, vhat, leader_p, leader_q, eso


def _team_tick(scenario, t, dt, x, v, vhat, leader_p, leader_q, eso):
    team = scenario.controller
    n = scenario.n_followers
    ptr, index = all_others(n)
    heard = make_heard(n, scenario.graph.n_leaders, n)
    scratch = make_scratch(n - 1 + len(scenario.barriers))
    u, u_bar = np.zeros((n, 3)), np.zeros((n, 3))
    eso, vhat_state = eso.copy(), vhat.copy()
    report = make_report(n)
    bad = team_tick(t, dt, team, x, v, vhat.copy(), np.zeros(n), leader_p, leader_q, ptr, index,
                    eso, vhat_state, make_escape(n), make_active_sets(n), heard, scratch, u, u_bar,
                    report)  # fmt: skip
    return u, u_bar, eso, vhat_state, report, bad


@pytest.mark.parametrize("name", ["paper-ecbf", "team-template", "obstacle-field"])
def test_the_team_tick_is_the_law_called_for_each_follower(name):
    scenario = safehull.load_scenario(name)
    rng = np.random.default_rng(3)
    dt = scenario.control_dt
    for _ in range(10):
        x, v, vhat, p, q, eso = _random_tick(scenario, rng)
        u, u_bar, eso_new, vhat_new, report, bad = _team_tick(scenario, 3.0, dt, x, v, vhat, p,
                                                              q, eso)  # fmt: skip
        assert bad == 0
        for i in range(scenario.n_followers):
            heard = _inbox(scenario, i, x, v, vhat, p, q)
            ui, ubi, esoi, vhati, (status, modified, slack, rows, fallback) = _law(
                scenario, i, 3.0, dt, x, v, heard, eso[i], vhat[i]
            )
            np.testing.assert_array_equal(u[i], ui)
            np.testing.assert_array_equal(u_bar[i], ubi)
            np.testing.assert_array_equal(eso_new[i], esoi)
            np.testing.assert_array_equal(vhat_new[i], vhati)
            assert (report.status[i], report.modified[i], report.rows[i]) == (
                status, modified, rows)  # fmt: skip
            assert report.slack[i] == slack and report.fallback[i] == fallback


@pytest.mark.parametrize("name", ["paper-ecbf", "team-template", "obstacle-field"])
def test_poisoning_what_a_follower_must_not_read_changes_nothing(name):
    scenario = safehull.load_scenario(name)
    graph = scenario.graph
    n = scenario.n_followers
    rng = np.random.default_rng(7)
    for _ in range(10):
        x, v, vhat, p, q, eso = _random_tick(scenario, rng)
        clean = _team_tick(scenario, 3.0, scenario.control_dt, x, v, vhat, p, q, eso)
        for i in range(n):
            others = [j for j in range(n) if j != i]
            bad_eso, bad_vhat = eso.copy(), vhat.copy()
            bad_eso[others] = np.nan  # other followers' ESO states
            # the estimates of followers i does not listen to
            bad_vhat[[j for j in others if graph.follower_adjacency[i, j] == 0.0]] = np.nan
            unheard = graph.leader_adjacency[i] == 0.0
            bad_p, bad_q = p.copy(), q.copy()
            bad_p[unheard] = np.nan
            bad_q[unheard] = np.nan
            poisoned = _team_tick(scenario, 3.0, scenario.control_dt, x, v, bad_vhat, bad_p,
                                  bad_q, bad_eso)  # fmt: skip
            for a, b in zip(clean[:4], poisoned[:4], strict=True):
                np.testing.assert_array_equal(a[i], b[i])
            assert np.all(np.isfinite(clean[0][i]))
            assert clean[4].status[i] == poisoned[4].status[i]


def test_the_simulator_never_shows_the_controllers_the_true_disturbance():
    """One control period of the compiled loop with the plant's Delta NaN gives the same
    commands and observer states: the true disturbance reaches no follower (it reaches
    only the plant, whose step after the period then fails)."""
    from safehull.sim.assemble import copy_state, setup
    from safehull.sim.loop import run_steps

    scenario = safehull.load_scenario("team-template")
    clock, plant, world, team, state, log = setup(scenario)
    rng = np.random.default_rng(5)
    state.plant.x[:] += rng.normal(scale=0.2, size=state.plant.x.shape)
    state.plant.v[:] = rng.normal(scale=0.5, size=state.plant.v.shape)
    poisoned = copy_state(state)
    poisoned.plant.delta[:] = np.nan
    k = clock.control_every * round(2.0 / scenario.control_dt)  # a control step at t = 2 s
    for s in (state, poisoned):
        run_steps(k, k + 1, clock, plant, world, team, s, log)  # the loop already compiled
    assert poisoned.recorder.counters[C_FOLLOWER_TICKS] == state.recorder.counters[
        C_FOLLOWER_TICKS] == scenario.n_followers  # fmt: skip
    np.testing.assert_array_equal(state.controller.u, poisoned.controller.u)
    np.testing.assert_array_equal(state.controller.eso, poisoned.controller.eso)
    assert np.isfinite(state.plant.x).all() and not np.isfinite(poisoned.plant.x).all()


def test_a_tick_of_another_length_discretizes_the_eso_for_it():
    """follower_law with dt off the cached period equals the law whose cache was made
    for that dt (scipy's expm), to round-off; with the cached period it is the cache."""
    scenario = safehull.load_scenario("paper-ecbf")
    team = scenario.controller
    rng = np.random.default_rng(11)
    x, v, vhat, p, q, eso = _random_tick(scenario, rng)
    for dt in (0.0137, 0.004, 0.02):
        phi, gamma = eso_discretization(scenario.eso_bandwidth, dt)
        for i in range(scenario.n_followers):
            heard = _inbox(scenario, i, x, v, vhat, p, q)
            fresh = _law(scenario, i, 1.0, dt, x, v, heard, eso[i], vhat[i])
            cached_design = _design(team, i)._replace(eso_dt=dt, eso_phi=phi[i],
                                                      eso_gamma=gamma[i])  # fmt: skip
            cached = _law(scenario, i, 1.0, dt, x, v, heard, eso[i], vhat[i], cached_design)
            np.testing.assert_array_equal(fresh[0], cached[0])  # the command: no ESO in it
            np.testing.assert_allclose(fresh[2], cached[2], rtol=1e-12, atol=1e-12)
            assert not np.array_equal(fresh[2], _law(scenario, i, 1.0, scenario.control_dt, x,
                                                     v, heard, eso[i], vhat[i])[2])  # fmt: skip


def test_the_inbox_counts_are_what_the_law_reads():
    """A follower that hears nothing (all counts 0) gets the command of an isolated
    vehicle: u_bar = -g_bar - rho v - Delta_hat - k4 v + (its own FTO rate, 0 here)."""
    scenario = safehull.load_scenario("paper-nominal")
    team = scenario.controller
    design = _design(team, 0)
    heard = make_heard(3, 3, 3)
    for buf in heard[1:]:
        buf[:] = np.nan  # stale buffers beyond the counts must not be read
    heard.counts[[NEIGHBOURS, LEADERS, SENSED]] = 0
    x, v = np.array([[1.0, 2.0, 3.0]]), np.array([[0.2, -0.1, 0.3]])
    eso = np.zeros((3, 3))
    eso[:, 2] = [0.01, 0.02, 0.03]
    u, u_bar, _, _, _ = _law(scenario, 0, 1.0, scenario.control_dt, x, v, heard, eso,
                             np.zeros(3), design)  # fmt: skip
    expected = -design.gravity - design.drag * v[0] - eso[:, 2] - design.k4 * v[0]
    np.testing.assert_allclose(u_bar, expected, rtol=1e-15, atol=1e-15)
    np.testing.assert_array_equal(u, u_bar)  # Case 1: no filter


@pytest.mark.parametrize("name", ["paper-ecbf", "obstacle-field"])
def test_a_follower_on_its_own_computer_runs_the_team_ticks_law(name):
    """follower_tick (one follower on its own copy of the bus, as `safehull follower`
    runs it) gives each follower exactly the team tick's outcome."""
    from safehull.control.team import follower_tick

    scenario = safehull.load_scenario(name)
    team, n = scenario.controller, scenario.n_followers
    ptr, index = all_others(n)
    rng = np.random.default_rng(11)
    for _ in range(5):
        x, v, vhat, p, q, eso = _random_tick(scenario, rng)
        u, u_bar, eso_new, vhat_new, report, _ = _team_tick(scenario, 2.0, scenario.control_dt,
                                                            x, v, vhat, p, q, eso)  # fmt: skip
        for i in range(n):
            heard = make_heard(n, scenario.graph.n_leaders, n)
            scratch = make_scratch(n - 1 + len(scenario.barriers))
            ui, ubi, esoi, vhati = np.zeros(3), np.zeros(3), eso[i].copy(), vhat[i].copy()
            status, modified, slack, rows, fallback = follower_tick(
                i, 2.0, scenario.control_dt, team, x, v, vhat.copy(), np.zeros(n), p, q, ptr,
                index, esoi, vhati, np.zeros(ESCAPE_WIDTH), False, make_active_sets(1)[0], heard,
                scratch, ui, ubi,
            )  # fmt: skip
            np.testing.assert_array_equal(ui, u[i])
            np.testing.assert_array_equal(ubi, u_bar[i])
            np.testing.assert_array_equal(esoi, eso_new[i])
            np.testing.assert_array_equal(vhati, vhat_new[i])
            assert (status, modified, rows, slack, fallback) == (
                report.status[i], report.modified[i], report.rows[i], report.slack[i],
                report.fallback[i])  # fmt: skip
