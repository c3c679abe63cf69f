"""safety.method in closed loop: the braking barrier keeps every margin where the ECBF's
QP goes infeasible, the box is held, and the paper's ECBF stays the default."""

from __future__ import annotations

import numpy as np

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
