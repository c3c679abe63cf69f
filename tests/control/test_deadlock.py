"""Deadlock (control/deadlock.py): the stall seen from the follower's own tick, the turn
of its nominal command, and in closed loop the symmetric swap of two groups of three,
stuck for good without the turn, every follower at its x_d with it."""

from __future__ import annotations

import numpy as np
import pytest

import safehull
from safehull.control.deadlock import (
    ESCAPE_LEFT,
    ESCAPE_WIDTH,
    ESCAPES,
    STALLED_FOR,
    STALLED_TOTAL,
    turn_nominal,
    watch_stall,
)
from safehull.control.team import follower_design


def _design(**overrides):
    sc = safehull.load_scenario("swap-6", overrides)
    return follower_design(sc.controller, 0)


def _tick(d, escape, v, y0, y, dt=0.01, literal=False):
    return watch_stall(d, escape, np.asarray(v, float), np.asarray(y0, float),
                       np.asarray(y, float), literal, dt)  # fmt: skip


def test_a_blocked_follower_at_rest_is_stalled_and_escapes_after_the_set_time():
    d = _design()
    escape = np.zeros(ESCAPE_WIDTH)
    ticks = int(round(d.deadlock_after / 0.01))
    started = [_tick(d, escape, [0.01, 0, 0], [1.0, 0, 0], [0.0, 0, 0]) for _ in range(ticks)]
    assert started[-1] and not any(started[:-1])
    assert escape[ESCAPES] == 1 and escape[ESCAPE_LEFT] == d.deadlock_hold
    assert escape[STALLED_TOTAL] == pytest.approx(d.deadlock_after)
    # While escaping nothing is counted; then the clock starts again.
    for _ in range(int(round(d.deadlock_hold / 0.01))):
        assert not _tick(d, escape, [0, 0, 0], [1.0, 0, 0], [0.0, 0, 0])
    assert escape[ESCAPE_LEFT] == pytest.approx(0.0, abs=1e-12) and escape[STALLED_FOR] == 0.0


@pytest.mark.parametrize("v, y0, y, why", [
    ([0.5, 0, 0], [1.0, 0, 0], [0.0, 0, 0], "moving"),
    ([0.0, 0, 0], [0.1, 0, 0], [0.0, 0, 0], "the nominal asks for nothing"),
    ([0.0, 0, 0], [1.0, 0, 0], [0.6, 0.3, 0], "the filter keeps most of it"),
])  # fmt: skip
def test_not_stalled(v, y0, y, why):
    d = _design()
    escape = np.zeros(ESCAPE_WIDTH)
    for _ in range(500):
        assert not _tick(d, escape, v, y0, y), why
    assert escape[STALLED_TOTAL] == 0.0 and escape[ESCAPES] == 0


def test_without_resolve_a_stall_is_counted_once_and_its_time_kept():
    d = _design(**{"safety.deadlock.resolve": False})
    escape = np.zeros(ESCAPE_WIDTH)
    for _ in range(1000):  # 10 s stalled
        assert not _tick(d, escape, [0, 0, 0], [1.0, 0, 0], [0.0, 0, 0])
    assert escape[ESCAPES] == 1 and escape[ESCAPE_LEFT] == 0.0
    assert escape[STALLED_FOR] == pytest.approx(10.0)


def test_the_turn_is_counter_clockwise_about_z_and_keeps_gravity_in_the_literal_form():
    d = _design()
    c, s = np.cos(d.deadlock_turn), np.sin(d.deadlock_turn)
    escaping = np.array([0.0, 1.0, 0.0, 0.0])
    y0 = np.array([2.0, 0.0, 0.5])
    assert turn_nominal(d, escaping, y0, False)
    np.testing.assert_allclose(y0, [2 * c, 2 * s, 0.5])
    literal = np.array([2.0, 0.0, 0.5 - d.gravity[2]])  # u carries -g_bar
    assert turn_nominal(d, escaping, literal, True)
    np.testing.assert_allclose(literal, [2 * c, 2 * s, 0.5 - d.gravity[2]])
    vertical = np.array([0.0, 0.0, -1.0])  # stacked: tilted about y instead
    assert turn_nominal(d, escaping, vertical, False)
    np.testing.assert_allclose(vertical, [-s, 0.0, -c])
    idle = np.array([2.0, 0.0, 0.5])
    assert not turn_nominal(d, np.zeros(ESCAPE_WIDTH), idle, False)
    np.testing.assert_array_equal(idle, [2.0, 0.0, 0.5])


@pytest.mark.parametrize("method", ["braking", "ecbf"])
def test_the_symmetric_swap_is_stuck_without_the_turn_and_resolved_with_it(method):
    stuck = safehull.simulate(safehull.load_scenario(
        "swap-6", {"safety.method": method, "safety.deadlock.resolve": False})).metrics  # fmt: skip
    assert stuck["deadlocks_detected"] >= 2 and stuck["stalled_at_end"]
    assert stuck["containment_error_final_max_m"] > 5.0
    done = safehull.simulate(safehull.load_scenario("swap-6", {"safety.method": method})).metrics
    assert done["deadlocks_detected"] >= 1 and not done["stalled_at_end"]
    assert done["containment_error_final_max_m"] < 0.2
    assert done["status"] == "ok" and done["collision_steps"] == 0
    assert done["min_safety_margin_m"] >= 0.0 and done["max_input_violation"] <= 1e-9
