import numpy as np
import pytest

from safehull.leaders import (
    LeaderManeuver,
    Morph,
    Move,
    VelocityRamp,
    Weave,
    evaluate_leaders,
    maneuver_conflicts,
    max_leader_acceleration,
)
from safehull.scenario.build import load_scenario


def _finite_difference_check(maneuver, t):
    h = 1e-5
    p_m, q_m, _ = evaluate_leaders(maneuver, t - h)
    p_p, q_p, _ = evaluate_leaders(maneuver, t + h)
    _, q, r = evaluate_leaders(maneuver, t)
    np.testing.assert_allclose((p_p - p_m) / (2 * h), q, atol=1e-6)
    np.testing.assert_allclose((q_p - q_m) / (2 * h), r, atol=1e-5)


def test_paper_maneuver_derivatives_are_exact():
    maneuver = load_scenario("paper-ecbf").maneuver
    t = np.random.default_rng(0).uniform(0, 100, 4000)
    _finite_difference_check(maneuver, t)


def test_paper_maneuver_values():
    maneuver = load_scenario("paper-ecbf").maneuver
    p, q, _ = evaluate_leaders(maneuver, np.array([0.0, 100.0]))
    np.testing.assert_allclose(p[0], [[14, 0, 10], [4, 0, 10], [-4, 0, 10]])  # printed p(0)
    np.testing.assert_allclose(q, 0.0, atol=1e-12)  # at rest at both ends
    # cruise at 1 m/s from the ramp mid-points 12.5 s to 82.5 s: 70 m along y.
    np.testing.assert_allclose(p[1, :, 1], 70.0, atol=1e-9)
    # docs/design.md: max ||r_j||_inf = 1.58 <= r_bar.
    r_max, _, _ = max_leader_acceleration(maneuver, 100.0)
    assert r_max == pytest.approx(1.58, abs=0.005)


def test_primitives_each():
    shape = ((1.0, 0.0, 0.0), (-1.0, 0.0, 0.0))
    cases = [
        Move(1.0, 3.0, (2.0, -1.0, 0.5)),
        VelocityRamp(0.5, 2.0, (0.0, 1.0, 0.0)),
        Weave(0.0, 4.0, (0.5, 0.2, 0.0), 2.0, 0.3, 1.0, 1.5),
        Morph(1.0, 2.0, ((0.0, 1.0, 0.0), (0.0, -1.0, 0.3))),
    ]
    t = np.linspace(-0.5, 5.0, 777)
    for prim in cases:
        maneuver = LeaderManeuver((0.0, 0.0, 0.0), shape, (prim,))
        _finite_difference_check(maneuver, t)
        p, q, r = evaluate_leaders(maneuver, np.array([-1.0, 10.0]))
        np.testing.assert_allclose(r, 0.0, atol=1e-12)
    # End states: move displaced, morph reached its shape, weave vanished.
    p, _, _ = evaluate_leaders(LeaderManeuver((0, 0, 0), shape, (cases[0],)), np.array([9.0]))
    np.testing.assert_allclose(p[0, 0], [3.0, -1.0, 0.5])
    p, _, _ = evaluate_leaders(LeaderManeuver((0, 0, 0), shape, (cases[3],)), np.array([9.0]))
    np.testing.assert_allclose(p[0], cases[3].shape)
    p, q, _ = evaluate_leaders(LeaderManeuver((0, 0, 0), shape, (cases[2],)), np.array([9.0]))
    np.testing.assert_allclose(p[0], shape, atol=1e-12)
    # Ramp: after the window the center moves at the target speed, having covered
    # the average-speed distance during the ramp.
    p, q, _ = evaluate_leaders(LeaderManeuver((0, 0, 0), shape, (cases[1],)), np.array([3.0]))
    np.testing.assert_allclose(q[0, 0], [0, 1, 0])
    np.testing.assert_allclose(p[0, 0, 1], 0.75 + 1.0)


def test_overlapping_ramps_are_reported():
    shape = ((0.0, 0.0, 0.0),)
    maneuver = LeaderManeuver(
        (0, 0, 0),
        shape,
        (
            VelocityRamp(0, 2, (1, 0, 0)),
            VelocityRamp(1, 3, (0, 0, 0)),
            Morph(0, 1, ((1, 0, 0), (2, 0, 0))),
        ),
    )
    problems = maneuver_conflicts(maneuver)
    assert any("overlaps" in p for p in problems)
    assert any("2 offsets" in p for p in problems)


def _rotating_maneuver():
    from safehull.leaders import LeaderManeuver, Morph, Move, Rotate

    return LeaderManeuver(
        (1.0, 2.0, 3.0),
        ((4.0, 0.0, 0.0), (0.0, 3.0, 1.0), (-2.0, -1.0, 0.0)),
        (
            Move(0.0, 10.0, (5.0, 0.0, 1.0)),
            Morph(1.0, 3.0, ((5.0, 0.0, 0.0), (0.0, 3.0, 1.0), (-2.0, -1.0, 0.5))),
            Rotate(3.0, 8.0, np.pi / 2, (0.0, 0.3, 1.0)),
            Morph(8.0, 9.0, ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))),
        ),
    )


def test_rotate_is_rigid_and_its_derivatives_are_exact():
    from safehull.leaders import evaluate_leaders

    maneuver = _rotating_maneuver()
    t = np.linspace(0.0, 10.0, 100_001)
    p, q, r = evaluate_leaders(maneuver, t)
    # During the rotation the offsets from the centre keep their lengths and mutual
    # distances: the hull turns, it does not shrink.
    during = (t >= 3.0) & (t <= 8.0)
    d01 = np.linalg.norm(p[during, 0] - p[during, 1], axis=1)
    d02 = np.linalg.norm(p[during, 0] - p[during, 2], axis=1)
    np.testing.assert_allclose(d01, d01[0], rtol=1e-12)
    np.testing.assert_allclose(d02, d02[0], rtol=1e-12)
    # q and r against central differences of p and q.
    h = t[1] - t[0]
    # Central differences are O(h) at the windows' ends, where the third derivative jumps.
    inner = (
        np.min(np.abs(t[1:-1, None] - np.array([0.0, 1.0, 3.0, 8.0, 9.0, 10.0])), axis=1) > 3 * h
    )
    dq = ((p[2:] - p[:-2]) / (2 * h))[inner]
    dr = ((q[2:] - q[:-2]) / (2 * h))[inner]
    np.testing.assert_allclose(dq, q[1:-1][inner], atol=1e-6)
    np.testing.assert_allclose(dr, r[1:-1][inner], atol=1e-5)
    # After the rotation the shape is the first shape turned by 90 degrees about the axis.
    from safehull.geometry import rotation_about

    axis = np.array([0.0, 0.3, 1.0]) / np.linalg.norm([0.0, 0.3, 1.0])
    before = np.array([(5.0, 0.0, 0.0), (0.0, 3.0, 1.0), (-2.0, -1.0, 0.5)])
    p8, _, _ = evaluate_leaders(maneuver, np.array([8.0]))
    centre8 = p8[0].mean(axis=0) - (before @ rotation_about(axis, np.pi / 2).T).mean(axis=0)
    turned = before @ rotation_about(axis, np.pi / 2).T
    np.testing.assert_allclose(p8[0] - centre8, turned, atol=1e-12)


def test_rotate_in_a_scenario_and_leaders_by_name():
    import safehull

    over = {
        "leaders.maneuver": [{"kind": "rotate", "start": 2.0, "end": 12.0, "angle_deg": 90.0}],
        "graph.edges": [["L1", 1], ["L2", 2], ["L3", 3], [1, 2], [2, 3]],
        "time.horizon_s": 14.0,
    }
    scenario = safehull.load_scenario("paper-ecbf", over)
    numbers = [[4, 1], [5, 2], [6, 3], [1, 2], [2, 3]]
    numbered = safehull.load_scenario("paper-ecbf", {**over, "graph.edges": numbers})
    np.testing.assert_array_equal(
        scenario.graph.adjacency.toarray(), numbered.graph.adjacency.toarray()
    )
    m = safehull.simulate(scenario).metrics
    assert m["status"] == "ok" and m["collision_steps"] == 0
    with pytest.raises(safehull.ScenarioError, match="L1..L3"):
        safehull.load_scenario("paper-ecbf", {"graph.edges": [["L7", 1], *numbers[1:]]})
    with pytest.raises(safehull.ScenarioError, match="overlaps"):
        safehull.load_scenario(
            "paper-ecbf",
            {
                "leaders.maneuver": [
                    {"kind": "rotate", "start": 2.0, "end": 12.0, "angle_deg": 90.0},
                    {"kind": "morph", "start": 5.0, "end": 6.0, "shape": np.eye(3).tolist()},
                ]
            },
        )
