"""The filter's options: disturbance margin modes, input forms, the general split (60),
and the sensing radius."""

import itertools

import numpy as np
import pytest

import safehull


def _certificate(result, scenario):
    """min over pairs and samples of h_ddot + K [h, h_dot] with the true Delta (51)."""
    metric, ds, K = scenario.metric, scenario.config.safety.safe_distance_m, scenario.ecbf_gains
    gravity = np.array([0.0, 0.0, -scenario.config.team.gravity])
    accel = result["u"] + gravity + scenario.drag[None] * result["v"] + result["delta"]
    x, v = result["x"], result["v"]
    worst = np.inf
    for i, j in itertools.combinations(range(x.shape[1]), 2):
        x_ij, v_ij, a_ij = x[:, i] - x[:, j], v[:, i] - v[:, j], accel[:, i] - accel[:, j]
        h = (x_ij**2 * metric).sum(-1) - ds**2
        hdot = 2 * (x_ij * v_ij * metric).sum(-1)
        hddot = 2 * (v_ij**2 * metric).sum(-1) + 2 * (x_ij * a_ij * metric).sum(-1)
        worst = min(worst, float((hddot + K[0] * h + K[1] * hdot).min()))
    return worst


@pytest.fixture(scope="module")
def estimate_run():
    scenario = safehull.load_scenario(
        "paper-ecbf-smooth", {"safety.disturbance_margin": "estimate"}
    )
    return scenario, safehull.simulate(scenario)


def test_estimate_margin_is_sound_and_less_conservative(estimate_run, paper_runs):
    """Erratum 6: after T1 the own estimate plus zeta1 replaces Delta_bar. Still safe
    (the certificate holds with the true Delta), and it gives the followers more room."""
    scenario, res = estimate_run
    m = res.metrics
    assert m["collision_steps"] == 0 and m["max_input_violation"] <= 1e-9
    settled = res["t"] >= scenario.eso_settle_time
    sub = safehull.results.result.Result(
        res.scenario_name,
        "",
        {
            k: (v[settled] if v.ndim and v.shape[0] == len(settled) else v)
            for k, v in res.arrays.items()
        },
        {},
        res.params,
    )
    assert _certificate(sub, scenario) >= -1e-9
    worst_case = paper_runs["paper-ecbf-smooth"].metrics
    assert m["min_safety_margin_m"] < worst_case["min_safety_margin_m"] - 0.05
    assert m["qp_modified_fraction"] < worst_case["qp_modified_fraction"]


def test_literal_input_form_bounds_u_itself():
    scenario = safehull.load_scenario(
        "paper-ecbf-smooth",
        {"safety.input_form": "literal", "safety.alpha": 12.0, "time.horizon_s": 70.0},
    )
    res = safehull.simulate(scenario)
    assert np.abs(res["u"]).max() <= 12.0 + 1e-9
    assert res.metrics["collision_steps"] == 0
    assert _certificate(res, scenario) >= -1e-9


def test_heterogeneous_alpha_split_and_bounds():
    """(60) with alpha = (2, 5, 8): each follower keeps its own bound and the pair
    constraints still add up to a safe team."""
    alpha = [2.0, 5.0, 8.0]
    scenario = safehull.load_scenario("paper-ecbf-smooth", {"safety.alpha": alpha})
    res = safehull.simulate(scenario)
    a = np.abs(res["a"]).max(axis=(0, 2))
    assert np.all(a <= np.array(alpha) + 1e-9)
    assert a[0] == pytest.approx(2.0, abs=1e-6)  # the tight one is used to its limit
    assert res.metrics["collision_steps"] == 0
    assert _certificate(res, scenario) >= -1e-9


def test_sensing_radius_limits_the_rows():
    """Followers sense each other only within the radius: a radius below every distance
    leaves the filter with no pair rows, i.e. the nominal law inside the input box."""
    blind = safehull.simulate(
        safehull.load_scenario(
            "paper-ecbf", {"safety.sensing_radius_m": 0.5, "safety.alpha": 100.0}
        )
    )
    nominal = safehull.simulate(safehull.load_scenario("paper-nominal"))
    np.testing.assert_allclose(blind["x"], nominal["x"], atol=1e-9)
    seeing = safehull.simulate(
        safehull.load_scenario("paper-ecbf", {"safety.sensing_radius_m": 6.0})
    )
    assert seeing.metrics["collision_steps"] == 0
