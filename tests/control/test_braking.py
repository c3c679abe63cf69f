"""The braking-distance barrier (control/braking.py, docs/safety-methods.md): its rows
against dh_B/dt by finite differences, the property it is built for (while h_B >= 0, the
box's braking command satisfies every single row), and the safe-start refusal."""

from __future__ import annotations

import numpy as np
import pytest

import safehull
from safehull.config.errors import ScenarioError
from safehull.control.barriers import SEGMENT, WALL
from safehull.control.braking import (
    BRAKING,
    braking_barrier,
    braking_row,
    braking_static_row,
    pair_deceleration,
    static_braking_barrier,
)
from safehull.control.ecbf import downwash_metric
from safehull.control.team import follower_design

METRIC = downwash_metric(1.5)
G = np.array([0.0, 0.0, -9.8])


def _pair_state(rng):
    x_i, x_j = rng.uniform(-4, 4, 3), rng.uniform(-4, 4, 3)
    return x_i, rng.uniform(-3, 3, 3), x_j, rng.uniform(-3, 3, 3)


def test_pair_rows_add_up_to_the_barrier_condition():
    """Both followers' rows (no disturbance): sum_i ||c|| (rhs_i - n_i . y_i) equals
    dh_B/dt + kappa h_B along v' = y + rho v, by central differences (B2)."""
    rng = np.random.default_rng(1)
    kappa, d_s = 1.7, 1.2
    checked = 0
    for _ in range(300):
        x_i, v_i, x_j, v_j = _pair_state(rng)
        rho_i, rho_j = rng.uniform(-0.3, 0.0, 3), rng.uniform(-0.3, 0.0, 3)
        beta_i, beta_j = rng.uniform(1, 6), rng.uniform(1, 6)
        beta = beta_i + beta_j
        if np.sqrt(METRIC @ (x_i - x_j) ** 2) < d_s + 0.2:
            continue
        y_i, y_j = rng.uniform(-5, 5, 3), rng.uniform(-5, 5, 3)
        a_i, a_j = y_i + rho_i * v_i, y_j + rho_j * v_j

        def h(t, x_i=x_i, v_i=v_i, x_j=x_j, v_j=v_j, a_i=a_i, a_j=a_j, beta=beta):
            return braking_barrier(x_i + v_i * t + 0.5 * a_i * t * t, v_i + a_i * t,
                                   x_j + v_j * t + 0.5 * a_j * t * t, v_j + a_j * t,
                                   METRIC, d_s, beta)  # fmt: skip

        step = 1e-5
        expected = (h(step) - h(-step)) / (2 * step) + kappa * h(0.0)
        rows = np.zeros((2, 4))
        n_i = braking_row(x_i, v_i, x_j, v_j, rho_i, rho_j, METRIC, d_s, beta_i, beta_j, kappa,
                          0.0, np.zeros(3), rows[0])  # fmt: skip
        n_j = braking_row(x_j, v_j, x_i, v_i, rho_j, rho_i, METRIC, d_s, beta_j, beta_i, kappa,
                          0.0, np.zeros(3), rows[1])  # fmt: skip
        got = n_i * (rows[0, 3] - rows[0, :3] @ y_i) + n_j * (rows[1, 3] - rows[1, :3] @ y_j)
        assert got == pytest.approx(expected, rel=1e-5, abs=1e-5)
        np.testing.assert_allclose(rows[0, :3], -rows[1, :3], atol=1e-12)  # one normal
        checked += 1
    assert checked > 150


def _corner(alpha_axes, normal):
    """The box's corner that maximizes -normal . y (braking along the row)."""
    return -alpha_axes * np.sign(normal)


@pytest.mark.parametrize("literal", [False, True])
def test_braking_command_satisfies_each_pair_row_while_h_b_is_nonnegative(literal):
    """The property (B3)-(B4) are built for: from any state with h_B >= 0 and a drag
    difference within (1 - f) A_i / share_i, follower i's box corner along its row (its
    braking command) satisfies its row, with the worst-case disturbance term; so does
    the neighbour's for its own row."""
    rng = np.random.default_rng(2)
    f, kappa, d_s, dbar = 0.8, 2.0, 2.0, 0.4
    checked = 0
    for _ in range(3000):
        alpha_i, alpha_j = rng.uniform(10.5, 14.0), rng.uniform(10.5, 14.0)
        beta_i = pair_deceleration(alpha_i, G, literal, METRIC, f, dbar)
        beta_j = pair_deceleration(alpha_j, G, literal, METRIC, f, dbar)
        x_i, v_i, x_j, v_j = _pair_state(rng)
        h_b = braking_barrier(x_i, v_i, x_j, v_j, METRIC, d_s, beta_i + beta_j)
        if not (0.0 <= h_b < 3.0):  # the interesting states: close to the boundary
            continue
        rho = rng.uniform(-0.05, 0.0, 3)
        for me, other, alpha, beta_me, beta_other in (
            ((x_i, v_i), (x_j, v_j), alpha_i, beta_i, beta_j),
            ((x_j, v_j), (x_i, v_i), alpha_j, beta_j, beta_i),
        ):
            row = np.zeros(4)
            braking_row(*me, *other, rho, rho, METRIC, d_s, beta_me, beta_other, kappa, dbar,
                        np.zeros(3), row)  # fmt: skip
            axes = alpha - (np.abs(G) if literal else 0.0)
            y = _corner(axes, row[:3])
            assert row[:3] @ y <= row[3] + 1e-9
        checked += 1
    assert checked > 200


def _braking_design(name="obstacle-field", **extra):
    sc = safehull.load_scenario(name, {"safety.method": "braking", **extra})
    return sc, follower_design(sc.controller, 0)


@pytest.mark.parametrize("buffer", [0.0, 0.3])
def test_static_rows_are_the_barrier_condition(buffer):
    """Walls, segments, spheres and cylinders: ||c|| (rhs - n . y) = dh_B/dt + kappa h_B
    by central differences (no disturbance; the follower's drag in the dynamics); with a
    buffer delta (B7), h_B of the surface moved out by delta (a wall's offset c - delta, an
    obstacle's distance + delta)."""
    sc, d = _braking_design(**{"safety.braking_buffer_m": buffer})
    assert d.method == BRAKING and d.braking_buffer == buffer
    barriers = sc.controller.barriers
    kinds = {int(b[0]) for b in barriers}
    rng = np.random.default_rng(3)
    zeros = np.zeros(3)
    checked = {k: 0 for k in kinds}
    for _ in range(3000):
        b = barriers[rng.integers(len(barriers))]
        x, v, y = rng.uniform(-20, 20, 3), rng.uniform(-3, 3, 3), rng.uniform(-4, 4, 3)
        x[2] = rng.uniform(0, 15)
        a = y + d.drag * v
        if int(b[0]) == SEGMENT:  # away from the seam between the side and the end caps
            e = b[4:6] - b[1:3]
            s = (x[:2] - b[1:3]) @ e / (e @ e)
            if min(abs(s), abs(s - 1.0)) < 0.05:
                continue

        moved = b.copy()
        if int(b[0]) == WALL:
            moved[4] -= buffer
        else:
            moved[7] += buffer

        def h(t, b=moved, x=x, v=v, a=a):
            return static_braking_barrier(
                b, x + v * t + 0.5 * a * t * t, v + a * t, d.alpha, d.gravity, False,
                d.braking_fraction, d.disturbance_bound, np.zeros(3), np.zeros(3),
            )  # fmt: skip

        h0 = h(0.0)
        if not (np.isfinite(h0) and np.isfinite(h(1e-5)) and np.isfinite(h(-1e-5))):
            continue
        step = 1e-5
        expected = (h(step) - h(-step)) / (2 * step) + d.braking_gain * h0
        row = np.zeros(4)
        braking_static_row(b, x, v, d, 0.0, zeros, zeros, np.zeros(3), np.zeros(3), row)
        if int(b[0]) == WALL:
            norm = 1.0
        else:
            c = np.sqrt(b[8:11]) * (x - _closest(b, x))
            norm = np.linalg.norm(np.sqrt(b[8:11]) * c / np.linalg.norm(c))
        assert norm * (row[3] - row[:3] @ y) == pytest.approx(expected, rel=1e-4, abs=1e-4)
        checked[int(b[0])] += 1
    assert all(n > 30 for n in checked.values()), checked


def _closest(b, x):
    from safehull.control.barriers import closest_point

    point = np.zeros(3)
    closest_point(b, x, np.zeros(3), point, np.zeros(3))
    return point


def test_braking_command_satisfies_each_static_row_while_h_b_is_nonnegative():
    """Against every barrier kind: from h_B >= 0 the box's corner along the row meets it
    (B5)-(B6), with the worst-case disturbance term."""
    sc, d = _braking_design()
    barriers = sc.controller.barriers
    rng = np.random.default_rng(4)
    zeros = np.zeros(3)
    checked = 0
    for _ in range(20000):
        b = barriers[rng.integers(len(barriers))]
        x, v = rng.uniform(-20, 20, 3), rng.uniform(-3, 3, 3)
        x[2] = rng.uniform(0, 15)
        h_b = static_braking_barrier(b, x, v, d.alpha, d.gravity, False, d.braking_fraction,
                                     d.disturbance_bound, np.zeros(3), np.zeros(3))  # fmt: skip
        if not (0.0 <= h_b < 3.0):
            continue
        row = np.zeros(4)
        braking_static_row(b, x, v, d, d.disturbance_bound, zeros, zeros, np.zeros(3),
                           np.zeros(3), row)  # fmt: skip
        y = _corner(np.full(3, d.alpha), row[:3])
        assert row[:3] @ y <= row[3] + 1e-9
        checked += 1
    assert checked > 200


def test_a_start_too_fast_to_brake_is_refused_with_the_reason():
    """Two followers closing at 8 m/s, 3 m apart (D_s = 2): braking at beta = 4.22 m/s^2
    (2 x (0.8 x 5 / 1.5 - 0.555)) stops in the 1 m left only from 2.9 m/s. Refused, naming
    the pair and the speeds."""
    overrides = {
        "safety.method": "braking",
        "team.initial_velocity": [[4.0, 0, 0], [-4.0, 0, 0], [0, 0, 0]],
        "team.initial_position": [[0.0, 0, 10], [3.0, 0, 10], [0, 20, 10]],
    }
    with pytest.raises(ScenarioError) as info:
        safehull.load_scenario("paper-ecbf", overrides)
    text = str(info.value)
    assert "team.initial_velocity" in text
    assert "followers 1 and 2 start closing at 8 m/s" in text
    assert "braking at 4.22 m/s^2" in text and "at most 2.91 m/s" in text
    # The same start, slow enough to brake in the gap: accepted.
    overrides["team.initial_velocity"] = [[1.0, 0, 0], [-1.0, 0, 0], [0, 0, 0]]
    sc = safehull.load_scenario("paper-ecbf", overrides)
    assert sc.safety_method == "braking" and sc.controller.method == BRAKING


def test_a_box_that_cannot_brake_against_the_disturbance_is_refused():
    with pytest.raises(ScenarioError, match="safety.braking_fraction"):
        safehull.load_scenario(
            "paper-ecbf", {"safety.method": "braking", "safety.disturbance_bound": 6.0}
        )
