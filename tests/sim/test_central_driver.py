"""The centralized filter's driver (sim.central): the laws, the team's QP between them and
the plant, the plant steps of each period in the compiled loop.

- With no pair row (no pair ever within the sensing radius) the team's QP answers the
  box's projection of the nominal commands exactly, as each follower's own QP does: the
  run then equals the compiled loop's bit for bit (the periods cut the same way, the
  observers, the log, the attitude map, the outcome counts).
- Head-on (swap-6) the team's QP keeps every pair (h >= 0 throughout) and its stalls are
  watched on its own answer (detected, resolved).
"""

from __future__ import annotations

import numpy as np
import pytest

import safehull
from safehull.control.team_qp import TeamQP
from safehull.sim.central import run_central


@pytest.mark.parametrize("name", ["paper-ecbf", "paper-ecbf-rigid"])
def test_with_no_pair_row_the_driver_is_the_compiled_loop(name):
    overrides = {"time.horizon_s": 3.0, "safety.safe_distance_m": 0.05,
                 "safety.sensing_radius_m": 0.1}  # fmt: skip
    loop = safehull.simulate(safehull.load_scenario(name, overrides))
    central = safehull.simulate(
        safehull.load_scenario(name, {**overrides, "safety.method": "centralized"})
    )
    # only the box binds (the opening transient saturates it)
    assert central.metrics["qp_modified_fraction"] == loop.metrics["qp_modified_fraction"] > 0
    keys = ["t", "x", "v", "u", "u_nominal", "vhat_desired", "delta_hat", "pair_margin"]
    keys += ["attitude", "thrust"] if name.endswith("rigid") else []
    for key in keys:
        np.testing.assert_array_equal(central[key], loop[key], err_msg=key)


def test_head_on_the_team_qp_keeps_every_pair_and_watches_its_stalls():
    scenario = safehull.load_scenario("swap-6", {"safety.method": "centralized"})
    qp = TeamQP(scenario.n_followers)
    run = run_central(scenario, team_qp=qp)
    result = safehull.simulate(scenario)
    m = result.metrics
    assert m["status"] == "ok" and m["collision_steps"] == 0
    assert m["min_safety_margin_m"] > 0.0 and np.nanmin(result["pair_margin"]) > 0.0
    assert m["qp_infeasible_steps"] == 0 and m["max_input_violation"] == 0.0
    assert m["deadlocks_detected"] > 0 and m["deadlocks_left"] == 0  # a symmetric jam, turned
    # six followers all sensing each other: one pattern; a solver only where the box's
    # projection of the nominal commands breaks a row
    periods = scenario.steps // scenario.control_every + 1
    assert qp.stats["patterns"] == 1 and qp.stats["failed"] == qp.stats["relaxed"] == 0
    assert 0 < qp.stats["solves"] < periods
    assert run.code == 0 and len(qp.solve_times) == periods


def test_an_infeasible_team_qp_is_counted_per_period_and_follower():
    """Two followers 0.6 m outside D_s closing at 4 m/s with a 2 m/s^2 box (an unsafe start,
    allowed): the team's QP cannot hold the pair; both give the pair rows up (RELAXED), each
    follower's run of relaxed ticks is one infeasible period (counted; not explained), the
    third follower, far away, never relaxes."""
    start = [[0.0, 0.0, 10.0], [2.6, 0.0, 10.0], [-6.0, 0.0, 10.0]]
    closing = [[2.0, 0.0, 0.0], [-2.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    overrides = {"time.horizon_s": 3.0, "safety.alpha": 2.0, "safety.method": "centralized",
                 "team.initial_position": start, "team.initial_velocity": closing}  # fmt: skip
    result = safehull.simulate(safehull.load_scenario("paper-ecbf", overrides,
                                                      allow_unsafe_start=True))  # fmt: skip
    m = result.metrics
    relaxed = np.asarray(result["qp_infeasible"], bool)
    assert m["status"] == "unsafe" and m["qp_infeasible_steps"] > 0
    assert relaxed[:, :2].any(axis=0).all() and not relaxed[:, 2].any()
    assert m["infeasible_periods"] == 2 and m["infeasible_events_unlisted"] == 2
