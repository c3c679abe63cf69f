"""The paper's two simulation cases and engine properties."""

import numpy as np
import pytest

import safehull


def test_case1_nominal_collides(paper_runs):
    m = paper_runs["paper-nominal"].metrics
    assert m["status"] == "unsafe"  # it lost the pair margin: never "ok"
    assert m["collision_steps"] > 0
    # docs/design.md, from an independent implementation: min ||Lambda^-1 x_ij|| = 1.44,
    # pair 2-3, t ~ 63 s; and the nominal input exceeds alpha (Fig. 7).
    assert m["min_safety_margin_m"] + 2.0 == pytest.approx(1.44, abs=0.01)
    assert m["min_safety_margin_pair"] == [2, 3]
    assert m["min_safety_margin_time_s"] == pytest.approx(63.0, abs=1.0)
    assert m["max_input_violation"] > 1.0
    # Theorem 3.4: containment is reached at steady state.
    assert m["containment_error_final_max_m"] < 0.01
    assert m["hull_distance_max_m"] < 0.01


def test_case2_ecbf_is_safe_and_respects_the_input_bound(paper_runs):
    m = paper_runs["paper-ecbf"].metrics
    assert m["status"] == "ok"
    assert m["collision_steps"] == 0
    assert m["min_safety_margin_m"] == pytest.approx(0.40, abs=0.02)  # docs/design.md: >= 2.4
    assert m["max_input_violation"] <= 1e-9
    assert m["qp_infeasible_steps"] == 0
    # erratum 9 (independent implementation): QP active on 63 % of the steps and a
    # 0.06-0.22 m containment error left after the maneuver with the paper's sgn.
    assert m["qp_modified_fraction"] == pytest.approx(0.63, abs=0.03)
    final = np.array(m["containment_error_final_m"])
    assert final.min() > 0.03 and final.max() < 0.3


def test_case2_smooth_fto_returns_into_the_hull(paper_runs):
    m = paper_runs["paper-ecbf-smooth"].metrics
    assert m["collision_steps"] == 0
    assert m["max_input_violation"] <= 1e-9
    assert m["containment_error_final_max_m"] <= 0.01
    assert m["qp_modified_fraction"] < paper_runs["paper-ecbf"].metrics["qp_modified_fraction"]


@pytest.mark.parametrize("name", ["paper-nominal", "paper-ecbf", "paper-ecbf-smooth"])
def test_observer_bounds_hold_in_closed_loop(paper_runs, name):
    m = paper_runs[name].metrics
    assert m["eso_error_max_after_settle"] <= m["eso_error_bound"]
    res = paper_runs[name]
    fto_err = np.linalg.norm(res["vhat_desired"] - res["v_desired"], axis=-1)
    assert fto_err.max() < 0.05  # v_hat_d(0) = v_d(0) = 0 and (24) keeps it there


def test_logged_desired_positions_are_the_containment_combination(paper_runs):
    res = paper_runs["paper-ecbf"]
    weights = np.array([[5, 2, 1], [2, 4, 2], [1, 2, 5]]) / 8
    np.testing.assert_allclose(
        res["x_desired"], np.einsum("nm,tmk->tnk", weights, res["leader_p"]), atol=1e-12
    )


def test_deterministic():
    scenario = safehull.load_scenario(
        "paper-ecbf", {"time.horizon_s": 20.0, "disturbance.random": {"rms": [0.1, 0.1, 0.05]}}
    )
    a, b = safehull.simulate(scenario), safehull.simulate(scenario)
    for name in a.arrays:
        assert np.array_equal(a[name], b[name]), name
    c = safehull.simulate(
        safehull.load_scenario(
            "paper-ecbf",
            {"time.horizon_s": 20.0, "seed": 1, "disturbance.random": {"rms": [0.1, 0.1, 0.05]}},
        )
    )
    assert not np.array_equal(a["x"], c["x"])


def test_euler_and_rk4_agree_to_first_order():
    over = {"time.horizon_s": 10.0}
    rk4 = safehull.simulate(safehull.load_scenario("paper-ecbf-smooth", over))
    euler = safehull.simulate(
        safehull.load_scenario("paper-ecbf-smooth", {**over, "time.integrator": "euler"})
    )
    diff = np.abs(rk4["x"] - euler["x"]).max()
    assert 1e-6 < diff < 5e-3


def test_control_rate_slower_than_plant():
    """Zero-order hold: with control at 100 Hz the command is constant over 10 plant steps
    and the closed loop still reaches containment."""
    res = safehull.simulate(
        safehull.load_scenario("paper-nominal", {"time.control_dt_s": 0.01, "time.log_dt_s": 0.01})
    )
    assert res.metrics["containment_error_final_max_m"] < 0.02


def test_divergence_is_reported_not_raised():
    """High gains sampled at 10 Hz make the loop unstable: the state overflows, and the run
    stops with status 'diverged' and the samples logged until then."""
    res = safehull.simulate(
        safehull.load_scenario(
            "paper-nominal",
            {
                "time.control_dt_s": 0.1,
                "time.log_dt_s": 0.1,
                "observers.eso_bandwidth": 1.0,
                "nominal.k3": 40.0,
                "nominal.k4": 40.0,
                "time.horizon_s": 60.0,
            },
        )
    )
    assert res.metrics["status"] == "diverged"
    assert 1.0 < res.metrics["diverged_at_s"] < 60.0
    assert res["t"][-1] < res.metrics["diverged_at_s"]
    assert np.all(np.isfinite(res["x"]))


@pytest.mark.parametrize("offset", [1e-6, 1e-5, 3e-5])
def test_line_of_three_closing_keeps_the_box_and_stays_bounded(offset):
    """The issue's run: three followers in a line closing at 0.5 m/s, the middle one a
    micrometre off the line. The old fast path returned commands of 1e9 m/s^2 with status
    ok; now every command is inside the box and the team stays near its hull."""
    res = safehull.simulate(
        safehull.load_scenario(
            "paper-ecbf",
            {
                "team.initial_position": [[-3.0, 0.0, 10.0], [0.0, offset, 10.0], [3.0, 0.0, 10.0]],
                "team.initial_velocity": [[0.5, 0.0, 0.0], [0.0, 0.0, 0.0], [-0.5, 0.0, 0.0]],
                "time.horizon_s": 8.0,
            },
        )
    )
    m = res.metrics
    assert m["status"] == "ok" and m["max_input_violation"] == 0.0
    a = res["a"]
    assert np.abs(a).max() <= 5.0 * (1 + 1e-12)
    assert np.abs(res["x"]).max() < 100.0
    assert m["min_safety_margin_m"] >= 0.0 or m["qp_infeasible_steps"] > 0
