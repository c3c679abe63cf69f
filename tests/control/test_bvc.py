"""Buffered Voronoi cells (control/bvc.py, (BVC1)-(BVC2)): the two faces of a pair keep
any two points inside them D_s apart in the downwash metric, each follower starts half the
gap from its face, and the law's rows are the ECBF wall rows of those faces."""

from __future__ import annotations

import numpy as np

import safehull
from safehull.control.barriers import wall_row
from safehull.control.bvc import BVC, cell_wall
from safehull.control.ecbf import downwash_metric

METRIC = downwash_metric(1.5)
SAFE = 2.0


def test_two_cells_keep_any_points_inside_them_safe_distance_apart():
    rng = np.random.default_rng(1)
    n_i, n_j = np.zeros(3), np.zeros(3)
    root = np.sqrt(METRIC)
    for _ in range(300):
        x_i, x_j = rng.normal(scale=3.0, size=(2, 3))
        c_i = cell_wall(x_i, x_j, METRIC, SAFE, n_i)
        c_j = cell_wall(x_j, x_i, METRIC, SAFE, n_j)
        np.testing.assert_allclose(n_i, -n_j, atol=1e-12)  # one bisector, two sides
        # Follower i starts (||z_ij|| - D_s) / 2 from its face in z = Lambda^-1 x.
        z = root * (x_j - x_i)
        d = np.linalg.norm(z)
        stretch = np.linalg.norm(root * z / d)  # ||Lambda^-1 n_z||
        np.testing.assert_allclose((c_i - n_i @ x_i) * stretch, 0.5 * (d - SAFE), atol=1e-12)
        # Random points moved into each cell are D_s apart or more.
        p = x_i + rng.normal(scale=2.0, size=(50, 3))
        q = x_j + rng.normal(scale=2.0, size=(50, 3))
        p -= np.maximum(p @ n_i - c_i, 0.0)[:, None] * n_i
        q -= np.maximum(q @ n_j - c_j, 0.0)[:, None] * n_j
        distance = np.sqrt((((p[:, None, :] - q[None, :, :]) * root) ** 2).sum(axis=2))
        assert distance.min() >= SAFE - 1e-9
    assert np.isnan(cell_wall(x_i, x_i, METRIC, SAFE, n_i))  # coinciding: no face


def test_the_law_keeps_the_follower_in_its_cells_with_the_ecbf_wall_rows():
    from test_follower_inputs import _design, _inbox, _law, _random_tick

    scenario = safehull.load_scenario("paper-ecbf")
    design = _design(scenario.controller, 0)._replace(method=BVC)
    rng = np.random.default_rng(5)
    for _ in range(20):
        x, v, vhat, p, q, eso = _random_tick(scenario, rng)
        heard = _inbox(scenario, 0, x, v, vhat, p, q)
        _, _, _, _, outcome = _law(scenario, 0, 0.0, scenario.control_dt, x, v, heard,
                                   eso[0], vhat[0], design)  # fmt: skip
        assert outcome[3] == scenario.n_followers - 1  # one face per sensed follower
    # The rows themselves, against wall_row on each face (the scratch after a tick).
    from safehull.control.deadlock import ESCAPE_WIDTH
    from safehull.control.follower import compiled_follower_law, make_scratch
    from safehull.control.qp_warm import make_active_sets

    scratch = make_scratch(scenario.n_followers - 1)
    compiled_follower_law(0.0, scenario.control_dt, design, x[0].copy(), v[0].copy(), heard,
                          eso[0].copy(), vhat[0].copy(), np.zeros(ESCAPE_WIDTH), False,
                          make_active_sets(1)[0], scratch, np.zeros(3), np.zeros(3))  # fmt: skip
    normal, expected = np.zeros(3), np.zeros(4)
    for r, j in enumerate(range(1, scenario.n_followers)):
        offset = cell_wall(x[0], x[j], design.metric, design.safe_distance, normal)
        wall_row(normal, offset, x[0], v[0], design.drag, design.gain_h, design.gain_hdot,
                 design.disturbance_bound, np.zeros(3), expected)  # fmt: skip
        np.testing.assert_allclose(scratch.rows[r], expected, rtol=1e-13, atol=1e-13)
        assert scratch.source[r] == r
