"""safety.method in closed loop: the braking barrier keeps every margin where the ECBF's
QP goes infeasible, the box is held, and the paper's ECBF stays the default."""

from __future__ import annotations

import numpy as np
import pytest

import safehull
from safehull.control.braking import BRAKING, ECBF


def _run(name, **overrides):
    return safehull.simulate(safehull.load_scenario(name, overrides))


def test_braking_holds_every_margin_in_the_corridor_with_far_fewer_infeasible_qps():
    """corridor-walls: the ECBF's rows contradict the box hundreds of times in the funnel
    (relaxed, erratum 8); the braking rows, which know the box, almost never, and no
    margin of a pair, wall or obstacle goes below zero."""
    ecbf = _run("corridor-walls").metrics
    braking = _run("corridor-walls", **{"safety.method": "braking"}).metrics
    assert ecbf["safety_method"] == "ecbf" and braking["safety_method"] == "braking"
    assert ecbf["qp_infeasible_steps"] > 100
    assert braking["qp_infeasible_steps"] * 10 < ecbf["qp_infeasible_steps"]
    assert braking["status"] == "ok" and braking["collision_steps"] == 0
    for key in ("min_safety_margin_m", "min_wall_margin_m", "min_obstacle_margin_m"):
        assert braking[key] >= 0.0, key
    assert braking["max_input_violation"] <= 1e-9


def test_the_method_reaches_the_compiled_design_and_ecbf_is_the_default():
    assert safehull.load_scenario("paper-ecbf").controller.method == ECBF
    sc = safehull.load_scenario("paper-ecbf", {"safety.method": "braking"})
    assert sc.controller.method == BRAKING
    # The same start and maneuver, other rows: other commands (the method is not ignored).
    a = _run("paper-ecbf", **{"time.horizon_s": 40.0}).arrays["u"]
    b = _run("paper-ecbf", **{"time.horizon_s": 40.0, "safety.method": "braking"}).arrays["u"]
    assert not np.array_equal(a, b)


def test_the_packed_swarm_keeps_every_pair_margin_with_the_braking_rows():
    """packed-swarm (100 followers 2.4 m apart for D_s = 2 m): the braking rows keep every
    pair margin with the box held, and any infeasible tick is explained; the paper's ECBF
    rows in the same run let pairs in."""
    braking = _run("packed-swarm").metrics
    assert braking["safety_method"] == "braking" and braking["status"] == "ok"
    assert braking["collision_steps"] == 0 and braking["min_safety_margin_m"] >= 0.0
    assert braking["max_input_violation"] <= 1e-9
    assert braking["infeasible_periods"] == len(braking["infeasible_events"])
    assert all(e["explained"] for e in braking["infeasible_events"])
    ecbf = _run("packed-swarm", **{"safety.method": "ecbf"}).metrics
    assert ecbf["status"] == "unsafe" and ecbf["collision_steps"] > 0
    # the stalls left at the end rest by goals the shrunk formation puts closer than D_s
    assert braking["deadlocks_left"] == 0
    assert braking["unreachable_goal_at_end"] == braking["stalled_at_end"] != []


def test_the_braking_rows_keep_the_swap_on_lossy_links_with_the_age_margin():
    """swap-6-lossy (150 ms delay, 30 % loss): the braking rows on the advanced message
    lowered by (B8) keep every pair margin and reach every x_d; the same rows on the
    message as received let a pair in."""
    robust = _run("swap-6-lossy").metrics
    assert robust["status"] == "ok" and robust["collision_steps"] == 0
    assert robust["min_safety_margin_m"] > 0.0 and robust["deadlocks_left"] == 0
    assert robust["containment_error_final_max_m"] < 1e-6
    plain = _run("swap-6-lossy", **{"comms.stale_rows": "as_received"}).metrics
    assert plain["status"] == "unsafe" and plain["min_safety_margin_m"] < 0.0


def test_the_braking_buffer_keeps_the_crowd_outside_every_margin():
    """crowd-pillars (100 followers squeezed between six pillars and each other): the braking
    rows let a pair rest at their boundary, and with no buffer the held commands and the
    crowd's relaxed pair rows push pairs and pillars millimetres inside (unsafe). With the
    shipped buffer (B7) every pair and pillar margin, measured against D_s itself, stays
    >= 0 with the box held, and every infeasible tick is explained."""
    shipped = _run("crowd-pillars").metrics
    assert safehull.load_scenario("crowd-pillars").controller.braking_buffer == 0.02
    assert shipped["status"] == "ok" and shipped["collision_steps"] == 0
    assert shipped["min_safety_margin_m"] >= 0.0 and shipped["min_obstacle_margin_m"] >= 0.0
    assert shipped["max_input_violation"] <= 1e-9
    assert shipped["qp_infeasible_steps"] > 0  # a crowd: the buffer is what keeps it
    assert all(e["explained"] for e in shipped["infeasible_events"])
    # who is stalled at the end has a goal inside a pillar's keep-out (or next to one who
    # does): the scenario's doing, no deadlock left by the filter
    assert shipped["deadlocked_at_end"] == [] and shipped["deadlocks_left"] == 0
    assert shipped["unreachable_goal_at_end"] == shipped["stalled_at_end"]
    bare = _run("crowd-pillars", **{"safety.braking_buffer_m": 0.0}).metrics
    assert bare["status"] == "unsafe" and bare["collision_steps"] > 0
    assert bare["min_safety_margin_m"] < 0.0


def test_the_hocbf_is_the_ecbf_with_its_class_k_gains_as_poles(paper_runs):
    """The classical HOCBF (psi_1 = h_dot + g1 h, psi_1_dot + g2 psi_1 >= 0) has the rows of
    the ECBF with poles -g1, -g2: K = [g1 g2, g1 + g2], and the same run bit for bit."""
    from safehull.control.ecbf import hocbf_gains, pole_placement_gains

    rng = np.random.default_rng(4)
    for g in rng.uniform(0.1, 10.0, (50, 2)):
        np.testing.assert_allclose(hocbf_gains(g), pole_placement_gains(-g), rtol=1e-12)
    hocbf = safehull.load_scenario("paper-ecbf", {"safety.method": "hocbf"})
    assert hocbf.controller.method == ECBF and hocbf.safety_method == "hocbf"
    assert (hocbf.controller.gain_h, hocbf.controller.gain_hdot) == (2.0, 3.0)
    run = safehull.simulate(hocbf)
    assert run.metrics["safety_method"] == "hocbf"
    reference = paper_runs["paper-ecbf"].arrays  # poles (-1, -2): K = [2, 3]
    for key, value in reference.items():
        np.testing.assert_array_equal(run.arrays[key], value, err_msg=key)
    other = {"time.horizon_s": 30.0}
    a = _run("paper-ecbf", **other, **{"safety.method": "hocbf", "safety.hocbf_gains": [3.0, 0.5]})
    b = _run("paper-ecbf", **other, **{"safety.poles": [-0.5, -3.0]})
    np.testing.assert_array_equal(a.arrays["u"], b.arrays["u"])


def test_the_hocbf_start_set_asks_psi_1_with_its_first_gain():
    """Followers 1 and 2 2.5 m apart closing at 0.6 m/s: h = 2.25 m^2, h_dot = -3 m^2/s.
    The ECBF (poles -1, -2: h_dot + 2 h = 1.5) and the HOCBF with g1 = 2 accept the start;
    the HOCBF with g1 = 1 (psi_1 = h_dot + h = -0.75 < 0) refuses it, naming its rule."""
    from safehull.config.errors import ScenarioError

    start = {
        "team.initial_position": [[0.0, 0.0, 10.0], [2.5, 0.0, 10.0], [0.0, 20.0, 10.0]],
        "team.initial_velocity": [[0.3, 0.0, 0.0], [-0.3, 0.0, 0.0], [0.0, 0.0, 0.0]],
    }
    safehull.load_scenario("paper-ecbf", start)
    safehull.load_scenario("paper-ecbf", {**start, "safety.method": "hocbf",
                                          "safety.hocbf_gains": [2.0, 1.0]})  # fmt: skip
    with pytest.raises(ScenarioError) as info:
        safehull.load_scenario("paper-ecbf", {**start, "safety.method": "hocbf"})
    (key, reason), *_ = info.value.problems
    assert key == "team.initial_velocity" and "followers 1 and 2" in reason
    assert "HOCBF" in reason and "h_dot(0) + 1 h(0) = -0.75" in reason


def test_potential_fields_run_without_a_qp_and_say_when_they_lose_a_margin():
    """safety.method = "apf" (APF1)-(APF3): the paper's case keeps its margins with the box
    held and no QP; head-on at speed (swap-6) the fields cannot brake in time, and the run
    says so (unsafe), where the braking rows keep every pair."""
    paper = _run("paper-ecbf", **{"safety.method": "apf"}).metrics
    assert paper["safety_method"] == "apf" and paper["status"] == "ok"
    assert paper["min_safety_margin_m"] > 0.0 and paper["max_input_violation"] <= 1e-9
    assert paper["qp_infeasible_steps"] == 0 and paper["qp_modified_fraction"] > 0.0
    swap = _run("swap-6", **{"safety.method": "apf"}).metrics
    assert swap["status"] == "unsafe" and swap["collision_steps"] > 0
    assert _run("swap-6").metrics["collision_steps"] == 0  # the braking rows, as shipped


def test_buffered_voronoi_cells_keep_the_paper_case_and_the_swap():
    """safety.method = "bvc" (BVC1)-(BVC2): each follower kept in its cells by the ECBF's
    wall rows keeps every pair of the paper's case and of the head-on swap."""
    for name in ("paper-ecbf", "swap-6"):
        m = _run(name, **{"safety.method": "bvc"}).metrics
        assert m["safety_method"] == "bvc" and m["status"] == "ok", name
        assert m["collision_steps"] == 0 and m["min_safety_margin_m"] > 0.0
        assert m["max_input_violation"] <= 1e-9
