"""The recorder: each follower's logged nearest-pair margin and its minimum over the run
against an independent computation from the logged positions."""

from __future__ import annotations

import numpy as np
import pytest

import safehull


def _pair_distance(x, metric):
    """||Lambda^-1 (x_i - x_j)|| for all i, j at every sample: (T, N, N)."""
    diff = x[:, :, None, :] - x[:, None, :, :]
    return np.sqrt((diff**2 * metric).sum(-1))


@pytest.mark.parametrize("name", ["paper-ecbf", "paper-nominal"])
def test_logged_nearest_margin_is_the_closest_follower(paper_runs, name):
    res = paper_runs[name]
    scenario = safehull.load_scenario(name)
    ds = scenario.config.safety.safe_distance_m
    dist = _pair_distance(res["x"], scenario.metric)
    n = dist.shape[1]
    dist[:, np.arange(n), np.arange(n)] = np.inf
    np.testing.assert_allclose(res["pair_margin"], dist.min(axis=2) - ds, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(res["nearest_follower"], dist.argmin(axis=2) + 1)
    # the run's minimum (every plant step) is at most the logged samples' minimum
    assert res.metrics["min_safety_margin_m"] <= res["pair_margin"].min() + 1e-12
    i, j = res.metrics["min_safety_margin_pair"]
    assert 1 <= i < j <= n


def test_figures_draw_the_pair_distances_from_positions(paper_runs):
    from safehull.metrics.margins import pair_distances

    res = paper_runs["paper-ecbf"]
    scenario = safehull.load_scenario("paper-ecbf")
    distances, pairs = pair_distances(res)
    dist = _pair_distance(res["x"], scenario.metric)
    for col, (i, j) in enumerate(pairs):
        np.testing.assert_allclose(distances[:, col], dist[:, i - 1, j - 1], atol=1e-12)
    assert pairs.tolist() == [[1, 2], [1, 3], [2, 3]]
