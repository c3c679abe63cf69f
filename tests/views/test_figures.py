"""Figures that scale: the hull's geometry, and what a large team's
figures show."""

from __future__ import annotations

import numpy as np
import pytest

import safehull
from safehull.metrics.margins import closest_pairs
from safehull.views.figures import plot_safety_margin, plot_views
from safehull.views.scene import hull_faces, hull_outline
from safehull.views.style import PAIR_CURVES_FOLLOWERS


def test_hull_outline_is_the_convex_hull_in_any_order(rng):
    """Every point is inside the closed outline (on the inner side of every edge), the
    vertices are input points, and the order of the input does not matter (a tetrahedron's
    projection is no bow-tie)."""
    for _ in range(50):
        points = rng.normal(size=(int(rng.integers(3, 12)), 2))
        ring = hull_outline(points)
        assert np.array_equal(ring[0], ring[-1])
        edges = np.diff(ring, axis=0)
        for a, e in zip(ring[:-1], edges, strict=True):
            cross = e[0] * (points[:, 1] - a[1]) - e[1] * (points[:, 0] - a[0])
            assert np.all(cross >= -1e-12)  # counter-clockwise, all inside
        assert all(any(np.array_equal(v, p) for p in points) for v in ring)
        shuffled = hull_outline(points[rng.permutation(len(points))])
        assert {tuple(v) for v in shuffled} == {tuple(v) for v in ring}


def test_degenerate_hulls_are_a_segment_or_a_point():
    line = np.array([[0.0, 0.0], [2.0, 1.0], [1.0, 0.5], [-1.0, -0.5]])
    ring = hull_outline(line)
    assert {tuple(v) for v in ring} == {(-1.0, -0.5), (2.0, 1.0)}
    assert np.array_equal(hull_outline(np.ones((3, 2))), np.ones((2, 2)))
    flat = np.array([[0.0, 0, 1], [4, 0, 1], [0, 3, 1], [1, 1, 1]])  # coplanar: one polygon
    faces = hull_faces(flat)
    assert len(faces) == 1 and len(faces[0]) == 3 and np.allclose(faces[0][:, 2], 1.0)
    tetra = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0.1, 0.1, 0.1]])
    assert len(hull_faces(tetra)) == 4  # the inner point is no vertex


@pytest.fixture(scope="module")
def swarm():
    return safehull.simulate(safehull.load_scenario("swarm-100", {"time.horizon_s": 10.0}))


def test_a_large_team_margin_figure_shows_the_closest_pair_not_every_pair(swarm):
    """Past PAIR_CURVES_FOLLOWERS followers: the closest-pair curve is the logged minimum
    at every sample, the labelled pairs are those that came closest, and the legend holds
    a handful of entries, not 4950."""
    n = swarm.params["n_followers"]
    assert n > PAIR_CURVES_FOLLOWERS
    fig = plot_safety_margin(swarm)
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert len(labels) <= 5
    closest = next(line for line in ax.get_lines() if line.get_label() == "closest pair")
    margin = np.asarray(swarm["pair_margin"])
    np.testing.assert_allclose(closest.get_ydata(), margin.min(axis=1) + 2.0, atol=1e-12)
    pairs = closest_pairs(swarm)
    assert pairs[0][2] == margin.min()  # the logged minimum (the metric is every step's)
    assert pairs[0][2] >= swarm.metrics["min_safety_margin_m"] - 1e-12
    assert len({(i, j) for i, j, _, _ in pairs}) == len(pairs) == 3
    assert [a.get_text() for a in ax.texts] == [f"{i}-{j}" for i, j, _, _ in pairs]


def test_views_fit_a_page_and_colour_a_large_team_by_a_colormap(swarm):
    fig = plot_views(swarm)
    width, height = fig.get_size_inches()
    assert width <= 16 and height <= 10
    assert any(ax.get_label() == "<colorbar>" for ax in fig.axes)


def test_obstacle_surfaces_lie_on_the_obstacles():
    """The one parametrisation every view draws: sphere points at the radius from the
    centre, cylinder points at the radius from the axis, spanning the given heights."""
    from safehull.shapes import obstacle_surface

    xs, ys, zs = obstacle_surface({"kind": "sphere", "center": [1.0, 2.0, 3.0],
                                   "radius_m": 0.5}, (0.0, 1.0))  # fmt: skip
    np.testing.assert_allclose(np.sqrt((xs - 1) ** 2 + (ys - 2) ** 2 + (zs - 3) ** 2), 0.5)
    xs, ys, zs = obstacle_surface({"kind": "cylinder", "center": [1.0, 2.0, 0.0],
                                   "radius_m": 0.7}, (-1.0, 4.0))  # fmt: skip
    np.testing.assert_allclose(np.hypot(xs - 1, ys - 2), 0.7)
    assert zs.min() == -1.0 and zs.max() == 4.0


def test_a_planar_team_is_drawn_without_a_singular_axis():
    """Every follower and leader at one height: the 3-D view gets a height of its own
    instead of matplotlib's singular-limits warning (which reached the terminal)."""
    import warnings

    from safehull.results.result import Result

    t = np.linspace(0.0, 1.0, 5)
    x = np.zeros((5, 3, 3))
    x[:, :, 0] = t[:, None] + np.arange(3)
    leaders = np.zeros((5, 4, 3))
    leaders[:, :, :2] = [[-1, -1], [4, -1], [4, 1], [-1, 1]]
    arrays = {"t": t, "x": x, "leader_p": leaders}
    result = Result("planar", "", arrays, {}, {"n_followers": 3, "n_leaders": 4})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig = plot_views(result)
    low, high = fig.axes[2].get_zlim()
    assert high - low >= 1.0 - 1e-9
