"""Sensing candidates from a uniform grid: the same lists as checking
every pair, and with them the engine's results."""

from __future__ import annotations

import numpy as np
import pytest

from safehull.control.ecbf import downwash_metric
from safehull.neighbours import brute_force_candidates, grid_candidates


def _grid(x, metric, radius, capacity=None):
    n = len(x)
    ptr = np.zeros(n + 1, dtype=np.int64)
    index = np.zeros(capacity if capacity is not None else max(1, n * (n - 1)), dtype=np.int64)
    cells = np.zeros((n, 3), dtype=np.int64)
    keys, order, done = (np.zeros(n, dtype=np.int64) for _ in range(3))
    total = grid_candidates(np.ascontiguousarray(x, float), metric, radius, ptr, index, cells,
                            keys, order, done)  # fmt: skip
    return total, ptr, index[: ptr[-1]]


@pytest.mark.parametrize("seed", range(8))
def test_grid_candidates_equal_brute_force(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 400))
    # clusters, a plane, and far outliers: cells of every occupancy
    centers = rng.uniform(-50, 50, size=(5, 3))
    x = centers[rng.integers(0, 5, n)] + rng.normal(scale=rng.uniform(0.2, 5.0), size=(n, 3))
    x[: n // 10, 2] = 0.0
    x[-1] = [1e4, -3e3, 7.0]
    metric = np.asarray(downwash_metric(rng.uniform(0.3, 2.0)), float) * rng.uniform(0.5, 2.0)
    for radius in (0.3, 1.0, 2.5, 10.0, 1e3):
        total, ptr, index = _grid(x, metric, radius)
        want_ptr, want_index = brute_force_candidates(x, metric, radius)
        assert total == len(want_index)
        np.testing.assert_array_equal(ptr, want_ptr)
        np.testing.assert_array_equal(index, want_index)


def test_grid_candidates_on_ties_lattices_and_bad_positions():
    # a lattice at exactly the radius: ties go the law's way (inside when h == R^2)
    g = np.arange(6, dtype=float)
    x = np.array([[a, b, c] for a in g for b in g for c in g[:2]])
    metric = np.ones(3)
    for radius in (1.0, np.sqrt(2.0), 2.0):
        total, ptr, index = _grid(x, metric, radius)
        want_ptr, want_index = brute_force_candidates(x, metric, radius)
        np.testing.assert_array_equal(ptr, want_ptr)
        np.testing.assert_array_equal(index, want_index)
    # a non-finite position is sensed by nobody and senses nobody
    y = np.array([[0.0, 0, 0], [0.5, 0, 0], [np.nan, 0, 0], [0.2, 0.1, np.inf]])
    _, ptr, index = _grid(y, metric, 5.0)
    assert index[ptr[0] : ptr[1]].tolist() == [1] and index[ptr[1] : ptr[2]].tolist() == [0]
    assert ptr[3] == ptr[2] == ptr[4]


def test_a_full_index_is_reported_not_overrun():
    x = np.zeros((10, 3))
    x[:, 0] = np.arange(10) * 0.1
    total, ptr, index = _grid(x, np.ones(3), 5.0, capacity=20)
    assert total == 90 and ptr[-1] == 20  # 90 needed, 20 kept, and said so
    assert np.all(np.diff(ptr) >= 0)


def _all_pairs_team(make_team):
    from safehull.control.team import all_others

    def team(scenario):
        built = make_team(scenario)
        ptr, index = all_others(scenario.n_followers)
        return built._replace(sensed_ptr=ptr, sensed_index=index, grid=False)

    return team


@pytest.mark.parametrize("radius", [3.0, 1e6])
def test_the_radius_limited_engine_equals_the_all_pairs_engine_bit_for_bit(monkeypatch, radius):
    """Candidates from the grid, or every other follower with the law dropping those beyond
    the radius: the same rows in the same order, so the same run to the last bit."""
    import safehull
    from safehull.sim import assemble

    sc = safehull.load_scenario("obstacle-field", {"safety.sensing_radius_m": radius,
                                                   "time.horizon_s": 12.0})  # fmt: skip
    grid = safehull.simulate(sc)
    monkeypatch.setattr(assemble, "make_team", _all_pairs_team(assemble.make_team))
    pairs = safehull.simulate(sc)
    for key in ("x", "v", "u", "u_nominal"):
        np.testing.assert_array_equal(grid[key], pairs[key], err_msg=key)
    assert grid.metrics["min_safety_margin_m"] == pairs.metrics["min_safety_margin_m"]
    # the recorder reads the lists (every pair within R, and some a little beyond): each
    # follower's nearest when within R; beyond, a farther one or none
    near = grid["pair_margin"]
    ds = sc.config.safety.safe_distance_m
    within = pairs["pair_margin"] + ds <= radius
    np.testing.assert_array_equal(near[within], pairs["pair_margin"][within])
    assert np.all(near[~within] >= pairs["pair_margin"][~within])
    assert np.all(near[~within] + ds > radius)
    if radius == 1e6:
        assert within.all()
    assert grid.metrics["sensing_overflow_ticks"] == 0
    if radius == 1e6:  # as if there were no radius
        monkeypatch.undo()
        free = safehull.simulate(safehull.load_scenario("obstacle-field",
                                                        {"time.horizon_s": 12.0}))  # fmt: skip
        np.testing.assert_array_equal(grid["x"], free["x"])


def test_a_radius_too_small_for_the_speed_bound_is_refused_and_speeding_is_counted():
    import safehull
    from safehull.config.errors import ScenarioError
    from safehull.neighbours import radius_needed

    with pytest.raises(ScenarioError) as err:
        safehull.load_scenario("obstacle-field", {"safety.sensing_radius_m": 3.0,
                                                  "safety.sensing_max_speed_m_s": 2.0})  # fmt: skip
    ((key, reason),) = [p for p in err.value.problems if p[0] == "safety.sensing_radius_m"]
    assert "below" in reason
    with pytest.raises(ScenarioError, match="needs safety.sensing_radius_m"):
        safehull.load_scenario("obstacle-field", {"safety.sensing_max_speed_m_s": 2.0})
    # the rule itself: monotone in every bound, D_s alone when nothing moves
    base = radius_needed(1.0, 5.0, np.ones(3), 2.0, 2.0, 0.01)
    assert radius_needed(0.0, 0.0, np.ones(3), 2.0, 2.0, 0.01) == pytest.approx(2.0)
    assert radius_needed(2.0, 5.0, np.ones(3), 2.0, 2.0, 0.01) > base
    assert radius_needed(1.0, 9.0, np.ones(3), 2.0, 2.0, 0.01) > base
    assert radius_needed(1.0, 5.0, np.ones(3), 2.0, 4.0, 0.01) < base
    # a bound the run breaks: the radius is accepted for it, and every faster period counted
    sc = safehull.load_scenario("obstacle-field", {"safety.sensing_radius_m": 50.0,
                                                   "safety.sensing_max_speed_m_s": 0.05,
                                                   "time.horizon_s": 6.0})  # fmt: skip
    run = safehull.simulate(sc)
    fast = np.linalg.norm(run["v"], axis=-1).max(axis=1) > 0.05
    assert fast.any() and run.metrics["sensing_speed_exceeded_ticks"] > 0
    assert run.metrics["sensing_speed_exceeded_ticks"] <= sc.steps // sc.control_every + 1


def test_verlet_lists_always_hold_every_pair_within_the_radius():
    """Rebuilt only after someone moved skin / 2, the lists still hold every pair within R
    at every step (and nothing beyond R + skin of the last build)."""
    from safehull.neighbours import refresh_candidates

    rng = np.random.default_rng(5)
    n, radius, skin = 150, 2.0, 0.4
    x = rng.uniform(0, 20, size=(n, 3))
    metric = np.array([1.0, 1.0, 0.5])
    ptr = np.zeros(n + 1, np.int64)
    index = np.zeros(n * (n - 1), np.int64)
    scratch = [np.zeros((n, 3), np.int64)] + [np.zeros(n, np.int64) for _ in range(3)]
    anchor, state = np.zeros((n, 3)), np.zeros(3, np.int64)
    steps = 300
    for _ in range(steps):
        x += rng.normal(scale=0.02, size=x.shape)
        refresh_candidates(x, metric, radius, skin, anchor, state, ptr, index, *scratch)
        lists = {(i, int(j)) for i in range(n) for j in index[ptr[i] : ptr[i + 1]]}
        want_ptr, want_index = brute_force_candidates(x, metric, radius)
        need = {(i, int(j)) for i in range(n) for j in want_index[want_ptr[i] : want_ptr[i + 1]]}
        assert need <= lists
        a_ptr, a_index = brute_force_candidates(anchor, metric, radius + skin)
        built = {(i, int(j)) for i in range(n) for j in a_index[a_ptr[i] : a_ptr[i + 1]]}
        assert lists == built
    assert 1 < state[2] < steps // 3  # rebuilt, but far from every step
