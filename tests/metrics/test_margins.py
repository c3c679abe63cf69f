"""One margin kernel: the station's record computes each follower's nearest-follower margin
with the recorder's formula, so a flight and a simulation report the same number for the
same positions; both agree with the definition ||Lambda^-1 x_ij|| - D_s written out."""

from __future__ import annotations

import numpy as np

from safehull.control.ecbf import downwash_metric
from safehull.metrics.margins import nearest_margins


def _by_definition(x, metric, ds):
    diff = x[:, :, None, :] - x[:, None, :, :]
    dist = np.sqrt((diff**2 * metric).sum(-1))
    n = x.shape[1]
    dist[:, np.arange(n), np.arange(n)] = np.inf
    dist = np.where(np.isnan(dist), np.inf, dist)
    return dist.min(axis=2) - ds, dist.argmin(axis=2)


def test_the_record_kernel_equals_the_recorders_log_bit_for_bit(paper_runs):
    for name in ("paper-nominal", "paper-ecbf"):
        result = paper_runs[name]
        metric = downwash_metric(result.params["downwash_scale"])
        ds = result.params["safe_distance_m"]
        margin, nearest = nearest_margins(result["x"], metric, ds)
        np.testing.assert_array_equal(margin, result["pair_margin"], err_msg=name)
        np.testing.assert_array_equal(nearest + 1, result["nearest_follower"], err_msg=name)
        # the run's smallest margin is the smallest logged one or below it (every step
        # counts, the log holds every log_dt)
        assert result.metrics["min_safety_margin_m"] <= margin.min() + 1e-12


def test_the_kernel_is_the_definition(rng):
    x = rng.normal(scale=3.0, size=(40, 7, 3))
    metric = downwash_metric(1.5)
    margin, nearest = nearest_margins(x, metric, 2.0)
    expected, which = _by_definition(x, metric, 2.0)
    np.testing.assert_allclose(margin, expected, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(nearest, which)


def test_unknown_positions_are_never_the_nearest_and_alone_is_inf(rng):
    x = rng.normal(scale=3.0, size=(5, 4, 3))
    x[:, 2] = np.nan  # a vehicle never heard
    margin, nearest = nearest_margins(x, np.ones(3), 1.0)
    assert not (nearest == 2).any()
    assert np.isinf(margin[:, 2]).all() and (nearest[:, 2] == -1).all()
    expected, _ = _by_definition(x[:, [0, 1, 3]], np.ones(3), 1.0)
    np.testing.assert_allclose(margin[:, [0, 1, 3]], expected, atol=1e-12)
    alone, who = nearest_margins(x[:, :1], np.ones(3), 1.0)
    assert np.isinf(alone).all() and (who == -1).all()


def test_a_tie_goes_to_the_lower_index_as_in_the_recorder():
    """Follower 1 (index 0) is as far from 2 as from 3: its nearest is 2 (index 1), the one
    the recorder keeps (it replaces its nearest only on a strictly smaller h)."""
    x = np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]])
    margin, nearest = nearest_margins(x, np.ones(3), 0.5)
    assert nearest[0].tolist() == [1, 0, 0]
    np.testing.assert_allclose(margin[0], [0.5, 0.5, 0.5])
