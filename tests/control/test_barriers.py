"""Walls and obstacles (control/barriers.py): the rows against the barrier's second
derivative by finite differences, invariance in closed loop, and the start check."""

from __future__ import annotations

import numpy as np
import pytest

import safehull
from safehull.control.barriers import (
    CYLINDER,
    SEGMENT,
    SPHERE,
    WALL,
    static_barrier_table,
    static_h_hdot,
    static_row,
)
from safehull.control.ecbf import downwash_metric

METRIC = downwash_metric(1.5)
TABLE = static_barrier_table(
    [("half_space", [1.0, 2.0, 0.5], 9.0), ("segment", [-3.0, 1.0], [4.0, 6.0], 0.2)],
    [("sphere", [2.0, -3.0, 1.0], 0.7), ("cylinder", [-4.0, -4.0, 0.0], 0.5)],
    2.0,
    METRIC,
)


def _h(b, x):
    return static_h_hdot(b, x, np.zeros(3), np.zeros(3), np.zeros(3))[0]


@pytest.mark.parametrize("index, kind", [(0, WALL), (1, SEGMENT), (2, SPHERE), (3, CYLINDER)])
def test_row_is_the_ecbf_condition(index, kind):
    """With no drag and no disturbance, ||A|| (rhs - n . a) = h'' + K1 h' + K0 h exactly,
    h'' taken by central differences along x + v t + a t^2 / 2."""
    b = TABLE[index]
    assert int(b[0]) == kind
    rng = np.random.default_rng(index)
    gain_h, gain_hdot = 2.0, 3.0
    checked = 0
    for _ in range(400):
        x = rng.uniform(-8, 8, 3)
        v = rng.uniform(-2, 2, 3)
        a = rng.uniform(-3, 3, 3)
        h, hdot = static_h_hdot(b, x, v, np.zeros(3), np.zeros(3))
        if kind == SEGMENT:  # away from the seam between the side and the end caps
            e = b[4:6] - b[1:3]
            s = (x[:2] - b[1:3]) @ e / (e @ e)
            if min(abs(s), abs(s - 1.0)) < 0.05:
                continue
        step = 1e-4
        path = [x + v * t + 0.5 * a * t * t for t in (-step, 0.0, step)]
        hdd = (_h(b, path[0]) - 2 * _h(b, path[1]) + _h(b, path[2])) / step**2
        row = np.zeros(4)
        static_row(b, x, v, np.zeros(3), gain_h, gain_hdot, 0.0, np.zeros(3), np.zeros(3),
                   np.zeros(3), np.zeros(3), row)  # fmt: skip
        if kind == WALL:
            norm = 1.0
        else:
            q = x.copy()
            if kind == SPHERE:
                q = b[1:4]
            elif kind == CYLINDER:
                q = np.array([b[1], b[2], x[2]])
            else:
                e = b[4:6] - b[1:3]
                s = np.clip((x[:2] - b[1:3]) @ e / (e @ e), 0.0, 1.0)
                q = np.array([*(b[1:3] + s * e), x[2]])
            norm = 2.0 * np.linalg.norm(b[8:11] * (x - q))
        expected = hdd + gain_hdot * hdot + gain_h * h
        assert norm * (row[3] - row[:3] @ a) == pytest.approx(expected, rel=1e-5, abs=1e-5)
        checked += 1
    assert checked > 300


def test_the_disturbance_term_is_the_followers_own():
    """The margin costs ||A|| Delta_bar (a pair's split share would be half of 2 ||A||)."""
    b = TABLE[2]
    x, v = np.array([5.0, 1.0, 2.0]), np.array([0.3, -0.2, 0.1])
    rows = []
    for term in (0.0, 0.4):
        row = np.zeros(4)
        static_row(b, x, v, np.zeros(3), 2.0, 3.0, term, np.zeros(3), np.zeros(3),
                   np.zeros(3), np.zeros(3), row)  # fmt: skip
        rows.append(row)
    assert rows[0][3] - rows[1][3] == pytest.approx(0.4)  # unit rows: ||A|| cancels
    wall = np.zeros(4)
    static_row(TABLE[0], x, v, np.zeros(3), 2.0, 3.0, 0.4, np.zeros(3), np.zeros(3),
               np.zeros(3), np.zeros(3), wall)  # fmt: skip
    static_row(TABLE[0], x, v, np.zeros(3), 2.0, 3.0, 0.0, np.zeros(3), np.zeros(3),
               np.zeros(3), np.zeros(3), rows[0])  # fmt: skip
    assert rows[0][3] - wall[3] == pytest.approx(0.4)


def _blocked(extra):
    over = {"time.horizon_s": 40.0, **extra}
    return safehull.simulate(safehull.load_scenario("paper-ecbf", over)).metrics


@pytest.mark.parametrize(
    "extra, key",
    [
        ({"safety.walls": [{"normal": [1.0, 0.0, 0.0], "offset_m": 8.5}]}, "wall"),
        ({"safety.walls": [{"start": [2.0, 3.0], "end": [9.0, 3.0], "thickness_m": 0.2}]}, "wall"),
        ({"safety.obstacles": [{"kind": "cylinder", "center": [6.0, 6.0, 0.0], "radius_m": 1.0}]},
         "obstacle"),
        ({"safety.obstacles": [{"kind": "sphere", "center": [4.0, 5.0, 10.0], "radius_m": 0.8}]},
         "obstacle"),
        ({"safety.walls": [{"normal": [1.0, 0.0, 0.0], "offset_m": 8.5}],
          "safety.input_form": "literal", "safety.alpha": 15.0}, "wall"),
    ],
)  # fmt: skip
def test_barriers_in_the_way_of_the_paper_maneuver_are_never_entered(extra, key):
    """The leaders' hull crosses the barrier; the filter keeps every follower out, under the
    paper's disturbance, and the pairs apart."""
    free = _blocked({**extra, "safety.enabled": False})
    m = _blocked(extra)
    assert m[f"min_{key}_margin_m"] >= 0.0
    assert m["collision_steps"] == 0 and m["max_input_violation"] == 0.0
    assert m["qp_infeasible_steps"] == 0
    # Without the filter the same followers go where the barrier stands.
    assert free[f"min_{key}_margin_m"] < 0.0


def test_a_start_inside_a_barrier_is_refused():
    with pytest.raises(safehull.ScenarioError, match="inside wall 1"):
        wall = {"normal": [1, 0, 0], "offset_m": 6.0}
        safehull.load_scenario("paper-ecbf", {"safety.walls": [wall]})
    with pytest.raises(safehull.ScenarioError, match="inside obstacle 1"):
        safehull.load_scenario(
            "paper-ecbf",
            {"safety.obstacles": [{"kind": "cylinder", "center": [4.5, 0.1, 0], "radius_m": 0.3}]},
        )
    with pytest.raises(safehull.ScenarioError, match="either normal"):
        safehull.load_scenario("paper-ecbf", {"safety.walls": [{"thickness_m": 1.0}]})


def test_corridor_walls_scenario_is_safe_and_leaves_no_room_to_bulge():
    result = safehull.simulate(safehull.load_scenario("corridor-walls"))
    m = result.metrics
    for key in ("min_safety_margin_m", "min_wall_margin_m", "min_obstacle_margin_m"):
        assert m[key] >= 0.0, key
    assert m["collision_steps"] == 0 and m["max_input_violation"] == 0.0
    assert "qp_infeasible_steps" in m
    t, x = result["t"], result["x"]
    corridor = (t >= 42.0) & (t <= 58.0)
    # Case 2 swings from 2.2 m to 5.3 m in x here; the walls (x = 2.2 and 5.8, each
    # follower 1 m wide) leave 3.2 m to 4.8 m.
    assert x[corridor, :, 0].min() >= 3.2 and x[corridor, :, 0].max() <= 4.8
    free = safehull.simulate(safehull.load_scenario("paper-ecbf-smooth"))
    bulge = free["x"][(free["t"] >= 42.0) & (free["t"] <= 58.0), :, 0]
    assert bulge.min() < 3.0 or bulge.max() > 5.0  # without walls it does bulge


def test_obstacle_field_is_safe_and_every_obstacle_matters():
    m = safehull.simulate(safehull.load_scenario("obstacle-field")).metrics
    assert m["min_obstacle_margin_m"] >= 0.0 and m["min_safety_margin_m"] >= 0.0
    assert m["collision_steps"] == 0 and m["max_input_violation"] == 0.0
    assert m["containment_error_final_max_m"] < 5e-3
    scenario = safehull.load_scenario("obstacle-field", {"safety.enabled": False})
    assert scenario.n_followers >= 6
    assert safehull.simulate(scenario).metrics["min_obstacle_margin_m"] < 0.0
