import numpy as np
import pytest
from scipy.optimize import minimize

from safehull.metrics.hull import hull_distance
from safehull.metrics.run import settle_time


def test_hull_distance_against_slsqp(rng):
    for _ in range(60):
        m = int(rng.integers(1, 6))
        vertices = rng.normal(size=(m, 3)) * 5
        point = rng.normal(size=3) * 6

        def objective(lam, vertices=vertices, point=point):
            return float(np.sum((vertices.T @ lam - point) ** 2))

        res = minimize(
            objective,
            np.full(m, 1 / m),
            method="SLSQP",
            bounds=[(0, 1)] * m,
            constraints=[{"type": "eq", "fun": lambda lam: lam.sum() - 1}],
            options={"ftol": 1e-14, "maxiter": 500},
        )
        assert abs(hull_distance(point, vertices) - np.sqrt(res.fun)) < 1e-5
    # A point inside the hull is at distance zero; a vertex too.
    tri = np.array([[0.0, 0, 0], [4, 0, 0], [0, 4, 0]])
    assert hull_distance(np.array([1.0, 1.0, 0.0]), tri) < 1e-6
    assert abs(hull_distance(np.array([1.0, 1.0, 2.0]), tri) - 2.0) < 1e-6


def test_settle_time():
    t = np.arange(10.0)
    assert settle_time(t, np.array([5, 4, 3, 0.1, 0.2, 0, 0, 0, 0, 0.0]), 0.5) == 3.0
    assert settle_time(t, np.zeros(10), 0.5) == 0.0
    assert settle_time(t, np.r_[np.zeros(9), 1.0], 0.5) is None


def test_hull_distances_in_closed_form_equal_least_squares(rng):
    """Point, segment and triangle hulls in closed form against the NNLS projection; the
    triangle's inside, outside, edge regions and a collinear triangle included."""
    import numpy as np

    from safehull.metrics.hull import hull_distance, hull_distances

    for m in (1, 2, 3):
        vertices = rng.normal(scale=3.0, size=(400, m, 3))
        if m == 3:
            vertices[:20, 2] = 0.5 * (vertices[:20, 0] + vertices[:20, 1])  # collinear
            vertices[20:40, :, 2] = 0.0  # flat in z, points on and off its plane
        points = rng.normal(scale=4.0, size=(400, 3))
        points[20:40, 2] = 0.0
        points[40:60] = vertices[40:60].mean(axis=1)  # the centroid: inside
        fast = hull_distances(points, vertices)
        slow = np.array([hull_distance(p, v) for p, v in zip(points, vertices, strict=True)])
        np.testing.assert_allclose(fast, slow, atol=1e-7)
        if m == 3:
            assert np.all(fast[40:60] < 1e-12)


def test_distances_to_a_shared_hull_equal_least_squares(rng):
    """The per-sample hull distance (inside by Qhull's facet planes, outside by the
    nearest boundary triangle) equals the NNLS projection, for polytopes, flat and
    collinear leader sets, points inside, on and outside."""
    from safehull.metrics.hull import distances_to_hull

    cases = [rng.normal(size=(m, 3)) * 3 for m in (4, 5, 6, 8)]
    flat = rng.normal(size=(5, 3))
    flat[:, 2] = 1.5
    line = np.outer(rng.normal(size=5), [1.0, 2.0, -0.5])
    for vertices in [*cases, flat, line]:
        points = np.vstack([rng.normal(size=(40, 3)) * 4, vertices[:2],
                            vertices.mean(axis=0, keepdims=True)])  # fmt: skip
        got = distances_to_hull(points, vertices)
        want = np.array([hull_distance(q, vertices) for q in points])
        np.testing.assert_allclose(got, want, atol=2e-5)


def test_largest_hull_distance_over_samples_equals_least_squares(rng):
    """The run metric's reduction: over S samples of N followers, each sample with its own
    leaders (M = 1, 2, 3 in closed form; 5, 8, flat and repeated leaders through Qhull), the
    largest distance equals the largest NNLS projection, and it is the sample and follower
    that have it."""
    from safehull.metrics.hull import largest_hull_distance

    samples, n = 30, 7
    flat = rng.normal(scale=2.0, size=(samples, 5, 3))
    flat[:, :, 2] = 1.0  # coplanar leaders: Qhull refuses, the polygon is measured
    repeated = rng.normal(scale=2.0, size=(samples, 6, 3))
    repeated[::3, 5] = repeated[::3, 4]  # a leader twice in some samples
    for leaders in [rng.normal(scale=2.0, size=(samples, m, 3)) for m in (1, 2, 3, 5, 8)] + [
        flat,
        repeated,
    ]:  # random polytopes: samples of several facet counts in one call
        x = rng.normal(scale=3.0, size=(samples, n, 3))
        want = np.array([[hull_distance(x[s, i], leaders[s]) for i in range(n)]
                         for s in range(samples)])  # fmt: skip
        assert largest_hull_distance(x, leaders) == pytest.approx(want.max(), abs=2e-5)
        # only one follower of one sample outside (the others at their sample's centroid):
        # the maximum must come from that sample's own leaders
        inside = np.repeat(leaders.mean(axis=1, keepdims=True), n, axis=1)
        inside[11, 4] = leaders[11, 0] + [0.0, 0.0, 9.0]
        far = hull_distance(inside[11, 4], leaders[11])
        assert largest_hull_distance(inside, leaders) == pytest.approx(far, abs=2e-5)


def test_a_goal_inside_a_keep_out_or_behind_one_is_out_of_reach_not_a_deadlock():
    """A cylinder of radius 0.5 m at the origin (keep-out 0.5 + D_s / 2 = 1.5 m, D_s = 2):
    follower 0's x_d 0.6 m from its axis is out of reach; follower 2's x_d is 1.8 m from
    where 0 rests (< D_s), so out of reach through 0; follower 1's x_d is free (a deadlock
    if stalled); follower 3 is out of reach but not stalled, so not listed; follower 4's
    x_d lies beyond a wall's margin."""
    from safehull.control.barriers import static_barrier_table
    from safehull.metrics.deadlock import unreachable_goals

    metric = np.array([1.0, 1.0, 1.0 / 1.5**2])
    table = static_barrier_table([("half_space", np.array([1.0, 0.0, 0.0]), 10.0)],
                                 [("cylinder", np.zeros(3), 0.5)], 2.0, metric)  # fmt: skip
    x_desired = np.array([[0.6, 0.0, 5.0], [8.0, 8.0, 5.0], [3.3, 0.0, 5.0], [-1.4, 0.3, 5.0],
                          [10.5, -8.0, 5.0]])  # fmt: skip
    x = np.array([[1.5, 0.0, 5.0], [6.0, 8.0, 5.0], [5.0, 0.0, 5.0], [-5.0, 0.0, 5.0],
                  [8.0, -8.0, 5.0]])  # fmt: skip
    assert unreachable_goals([0, 1, 2, 4], x, x_desired, table, metric, 2.0) == [0, 2, 4]
    # without the cylinder nobody is blocked but the one beyond the wall
    walls_only = table[:1]
    assert unreachable_goals([0, 1, 2, 4], x, x_desired, walls_only, metric, 2.0) == [4]
    assert unreachable_goals([], x, x_desired, table, metric, 2.0) == []


def test_a_follower_resting_at_an_out_of_reach_goal_blocks_whether_flagged_or_not():
    """crowd-pillars' end: follower 1 rests 0.2 m from its free goal, stalled, because
    follower 0 rests 1.8 m from that goal (< D_s) with its own goal inside a pillar's
    keep-out; the detector never flagged 0 (its keep-out row alone holds it). 1 is out of
    reach through 0 once 0 is known to rest, a deadlock when it is not; a follower that
    moves blocks nobody."""
    from safehull.control.barriers import static_barrier_table
    from safehull.metrics.deadlock import unreachable_goals

    metric = np.ones(3)
    table = static_barrier_table([], [("cylinder", np.zeros(3), 0.5)], 2.0, metric)
    x_desired = np.array([[0.6, 0.0, 5.0], [3.2, 0.0, 5.0]])
    x = np.array([[1.5, 0.0, 5.0], [3.4, 0.0, 5.0]])  # 0 rests 1.7 m from 1's goal
    assert unreachable_goals([1], x, x_desired, table, metric, 2.0) == []
    rests = np.array([True, True])
    assert unreachable_goals([1], x, x_desired, table, metric, 2.0, resting=rests) == [1]
    moving = np.array([False, True])
    assert unreachable_goals([1], x, x_desired, table, metric, 2.0, resting=moving) == []


def test_two_goals_closer_than_the_rows_keep_are_out_of_reach_not_a_deadlock():
    """A formation that asks two followers to stand 1.9 m apart (D_s = 2 m) cannot be
    reached by both: stalled near those goals, neither is a deadlock; a third goal 2.1 m
    from both is free; a 2 cm buffer (B7) makes 2.01 m too close as well."""
    from safehull.metrics.deadlock import unreachable_goals

    metric = np.ones(3)
    x_desired = np.array([[0.0, 0.0, 5.0], [1.9, 0.0, 5.0], [0.95, 2.1, 5.0], [10.0, 0, 5.0],
                          [12.01, 0.0, 5.0]])  # fmt: skip
    x = x_desired + np.array([-0.05, 0.05, 0.0])
    none = np.zeros((0, 11))
    assert unreachable_goals([0, 1, 2, 3], x, x_desired, none, metric, 2.0) == [0, 1]
    assert unreachable_goals([0, 2, 3, 4], x, x_desired, none, metric, 2.02) == [0, 3, 4]
