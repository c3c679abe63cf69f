"""ECBF rows (48)-(61) and the safety they certify."""

import itertools

import numpy as np
import pytest

import safehull
from safehull.control.ecbf import downwash_metric, ecbf_row, pole_placement_gains


def test_pole_placement_paper_gains():
    np.testing.assert_allclose(pole_placement_gains([-1.0, -2.0]), [2.0, 3.0])


def test_pole_placement_places_the_poles(rng):
    for _ in range(50):
        poles = -rng.uniform(0.1, 10.0, 2)
        K = pole_placement_gains(poles)
        A_s = np.array([[0.0, 1.0], [0.0, 0.0]]) - np.array([[0.0], [1.0]]) @ K[None, :]
        np.testing.assert_allclose(np.sort(np.linalg.eigvals(A_s).real), np.sort(poles), rtol=1e-9)
    with pytest.raises(ValueError):
        pole_placement_gains([1.0, -2.0])


def test_row_matches_the_printed_formulas(rng):
    metric = downwash_metric(1.5)
    lam_inv2 = np.diag(metric)
    for _ in range(200):
        x_i, x_j, v_i, v_j = (rng.normal(size=3) * 3 for _ in range(4))
        rho_i, rho_j = -rng.uniform(0, 0.2, 3), -rng.uniform(0, 0.2, 3)
        ds, K, share, dbar = 1.7, np.array([2.0, 3.0]), rng.uniform(0.2, 0.8), 0.4
        x_ij, v_ij = x_i - x_j, v_i - v_j
        h = x_ij @ lam_inv2 @ x_ij - ds**2  # (48)
        hdot = 2 * x_ij @ lam_inv2 @ v_ij  # (53)
        A = -2 * x_ij @ lam_inv2  # (56)
        b_bar = (
            K @ [h, hdot]
            + 2 * v_ij @ lam_inv2 @ v_ij
            - A @ (rho_i * v_i - rho_j * v_j)
            - 2 * np.linalg.norm(A) * dbar
        )  # (58)
        row = np.zeros(4)
        norm = ecbf_row(
            x_i, v_i, x_j, v_j, rho_i, rho_j, metric, ds, K[0], K[1], share, dbar, np.zeros(3), row
        )
        assert norm == pytest.approx(np.linalg.norm(A))
        np.testing.assert_allclose(row[:3] * norm, A, rtol=1e-12)
        assert row[3] * norm == pytest.approx(share * b_bar, rel=1e-10, abs=1e-10)  # (60)
        # The two halves add up to the pair constraint (59): A_ji = -A_ij, b_ji = b_ij.
        other = np.zeros(4)
        ecbf_row(
            x_j,
            v_j,
            x_i,
            v_i,
            rho_j,
            rho_i,
            metric,
            ds,
            K[0],
            K[1],
            1 - share,
            dbar,
            np.zeros(3),
            other,
        )
        np.testing.assert_allclose(other[:3], -row[:3], atol=1e-15)
        assert (row[3] + other[3]) * norm == pytest.approx(b_bar, rel=1e-10, abs=1e-10)


def test_ecbf_condition_holds_along_case2_with_true_disturbance(paper_runs):
    """(51): h_ddot + K [h, h_dot] >= 0 for every pair at every control sample, evaluated
    with the true Delta (unknown to the controller) and the applied command."""
    res = paper_runs["paper-ecbf"]
    scenario = safehull.load_scenario("paper-ecbf")
    metric, ds, K = scenario.metric, 2.0, scenario.ecbf_gains
    x, v, u, delta = res["x"], res["v"], res["u"], res["delta"]
    accel = u + np.array([0, 0, -9.8]) + scenario.drag[None] * v + delta  # (2)
    worst = np.inf
    for i, j in itertools.combinations(range(x.shape[1]), 2):
        x_ij, v_ij, a_ij = x[:, i] - x[:, j], v[:, i] - v[:, j], accel[:, i] - accel[:, j]
        h = (x_ij**2 * metric).sum(-1) - ds**2
        hdot = 2 * (x_ij * v_ij * metric).sum(-1)
        hddot = 2 * (v_ij**2 * metric).sum(-1) + 2 * (x_ij * a_ij * metric).sum(-1)  # (54)
        worst = min(worst, float((hddot + K[0] * h + K[1] * hdot).min()))
        assert h.min() > 0  # forward invariance of C_ij
    assert worst >= -1e-9
    # and the nominal command alone violates it somewhere (the filter is not idle)
    accel_nominal = res["u_nominal"] + np.array([0, 0, -9.8]) + scenario.drag[None] * v + delta
    i, j = 1, 2
    x_ij, v_ij = x[:, i] - x[:, j], v[:, i] - v[:, j]
    a_ij = accel_nominal[:, i] - accel_nominal[:, j]
    h = (x_ij**2 * metric).sum(-1) - ds**2
    hdot = 2 * (x_ij * v_ij * metric).sum(-1)
    hddot = 2 * (v_ij**2 * metric).sum(-1) + 2 * (x_ij * a_ij * metric).sum(-1)
    assert (hddot + K[0] * h + K[1] * hdot).min() < -0.1


CROSSING = """
name = "crossing"
[time]
horizon_s = 20.0
log_dt_s = 0.01
[team]
n_followers = 2
drag = [-0.1, -0.1, -0.05]
initial_position = [[-6.0, 0.05, 10.0], [6.0, -0.05, 10.0]]
[graph]
edges = [[3, 1], [4, 2]]
[leaders]
r_bar = 3.5
center = [0.0, 0.0, 10.0]
shape = [[-6.0, 0.0, 0.0], [6.0, 0.0, 0.0]]
[[leaders.maneuver]]
kind = "morph"
start = 1.0
end = 9.0
shape = [[6.0, 0.0, 0.0], [-6.0, 0.0, 0.0]]
[disturbance]
constant = [0.05, -0.05, 0.0]
sinusoids = [{ amplitude = [0.2, 0.2, 0.1], frequency = [1.0, 0.7, 1.3] }]
follower_phase_step = [1.0, 2.0, 0.5]
[observers]
fto_mode = "implicit"
[safety]
enabled = %s
safe_distance_m = 1.5
alpha = 6.0
"""


def test_head_on_swap_collides_without_filter_and_not_with_it():
    """Two followers swap places head on: the nominal law drives them through each other,
    the ECBF-QP keeps the safe set forward invariant."""
    nominal = safehull.simulate(safehull.scenario.parse_scenario(CROSSING % "false"))
    filtered = safehull.simulate(safehull.scenario.parse_scenario(CROSSING % "true"))
    assert nominal.metrics["collision_steps"] > 0
    assert filtered.metrics["collision_steps"] == 0
    assert filtered.metrics["min_safety_margin_m"] > 0
    assert filtered.metrics["max_input_violation"] <= 1e-9
    assert filtered.metrics["qp_modified_fraction"] > 0
