"""The guarantee's preconditions: Lemma 2.5's safe start (h and h_dot), the ESO starting at
the measurement, and the invariance of the safe set from every start the check accepts."""

from __future__ import annotations

import numpy as np
import pytest

import safehull
from safehull.cli.main import main
from safehull.config.errors import ScenarioError
from safehull.sim.assemble import initial_state

ISSUE_START = {"team.initial_velocity": [[0.0, 0.0, 0.0], [-3.0, 0.0, 0.0], [3.0, 0.0, 0.0]]}


def test_issue_start_is_refused_with_its_figures():
    with pytest.raises(ScenarioError) as info:
        safehull.load_scenario("paper-ecbf", ISSUE_START)
    (key, reason), *_ = info.value.problems
    # Followers 2 and 3 close at 6 m/s along x: h = ||Lambda^-1 x_23||^2 - D_s^2 of (48),
    # h_dot = 2 x_23^T Lambda^-2 v_23 of (53), and poles (-1, -2) ask h_dot + 2 h >= 0.
    positions = safehull.load_scenario("paper-nominal").initial_position
    x23 = positions[1] - positions[2]
    v23 = np.array([-6.0, 0.0, 0.0])
    metric = np.array([1.0, 1.0, 1.0 / 1.5**2])
    h = float(metric @ x23**2) - 4.0
    hdot = 2.0 * float(metric @ (x23 * v23))
    assert h > 0.0 and hdot + 2.0 * h < 0.0
    assert key == "team.initial_velocity" and "followers 2 and 3" in reason
    assert f"h(0) = {h:.3g}" in reason and f"= {hdot + 2.0 * h:.3g}" in reason


def test_unsafe_start_runs_only_when_allowed_and_is_reported(tmp_path, capsys):
    over = ["--set", "team.initial_velocity=[[0,0,0],[-3,0,0],[3,0,0]]", "--set",
            "time.horizon_s=2", "--no-figures", "--quiet"]  # fmt: skip
    assert main(["run", "paper-ecbf", "--out", str(tmp_path / "a"), *over]) == 2
    assert not (tmp_path / "a").exists()
    capsys.readouterr()
    # allowed to start, it collides: the run is unsafe (exit 4) unless that is accepted too
    assert main(["run", "paper-ecbf", "--out", str(tmp_path / "b"), "--allow-unsafe-start",
                 *over]) == 4  # fmt: skip
    err = capsys.readouterr().err
    assert "outside the guarantee" in err and "error: pair margin lost: first at t" in err
    metrics = safehull.load_result(tmp_path / "b").metrics
    assert metrics["guarantee"] == "outside: unsafe start" and metrics["status"] == "unsafe"
    assert metrics["min_safety_margin_m"] < 0.0  # it does collide, as the issue measured
    assert metrics["qp_infeasible_steps"] == 0
    assert main(["run", "paper-ecbf", "--out", str(tmp_path / "c"), "--allow-unsafe-start",
                 "--allow-unsafe", *over]) == 0  # fmt: skip


def test_eso_starts_at_the_measured_velocity():
    velocities = [[0.3, -0.2, 0.1], [0.0, 0.0, 0.0], [-0.1, 0.2, 0.0]]
    scenario = safehull.load_scenario("paper-ecbf", {"team.initial_velocity": velocities})
    eso = initial_state(scenario).controller.eso
    np.testing.assert_array_equal(eso[:, :, 0], scenario.initial_position)
    np.testing.assert_array_equal(eso[:, :, 1], np.array(velocities))
    np.testing.assert_array_equal(eso[:, :, 2], 0.0)


def test_moving_start_keeps_the_eso_bound_after_t1():
    """With v_hat(0) = 0 a start at 2 m/s broke zeta_1 after T_1 (issue: 0.150 > 0.086)."""
    velocities = [[2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 2.0]]
    result = safehull.simulate(
        safehull.load_scenario(
            "paper-ecbf",
            {
                "team.initial_velocity": velocities,
                "time.horizon_s": 3.0,
                "safety.disturbance_margin": "estimate",
            },
        )  # fmt: skip
    )
    m = result.metrics
    assert m["eso_error_max_after_settle"] <= m["eso_error_bound"]


def _random_team(rng):
    positions = rng.uniform(-4.0, 4.0, size=(3, 3))
    velocities = rng.uniform(-2.0, 2.0, size=(3, 3))
    return positions.tolist(), velocities.tolist()


def test_every_accepted_start_stays_safe_with_the_filter():
    """Invariance of the safe set (Lemma 2.5): from every random start the check accepts,
    with no disturbance, the ECBF-QP keeps h >= 0 unless the QP had to relax a row."""
    rng = np.random.default_rng(2026)
    accepted = refused = 0
    while accepted < 6:
        positions, velocities = _random_team(rng)
        overrides = {
            "team.initial_position": positions,
            "team.initial_velocity": velocities,
            "time.horizon_s": 4.0,
            "disturbance.sinusoids": [],
            "disturbance.constant": [0.0, 0.0, 0.0],
            "safety.disturbance_bound": 0.0,
            "safety.alpha": 50.0,
        }
        try:
            scenario = safehull.load_scenario("paper-ecbf", overrides)
        except ScenarioError as exc:
            assert all("Lemma 2.5" in reason for _, reason in exc.problems), exc.problems
            refused += 1
            continue
        accepted += 1
        m = safehull.simulate(scenario).metrics
        if m["qp_infeasible_steps"] == 0:
            assert m["min_safety_margin_m"] >= -1e-6, (positions, velocities, m)
    assert refused > 0
