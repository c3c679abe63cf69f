import numpy as np
import pytest

from safehull.graph.containment import (
    GraphError,
    containment_graph,
    fixed_time_bound,
    graph_from_adjacency,
)

PAPER_EDGES = [[4, 1], [5, 2], [6, 3], [1, 2], [2, 3]]


def test_paper_graph_exact_values():
    g = containment_graph(3, 3, PAPER_EDGES)
    np.testing.assert_array_equal(g.t1.toarray(), [[2, -1, 0], [-1, 3, -1], [0, -1, 2]])
    np.testing.assert_allclose(np.linalg.eigvalsh(g.t1.toarray()), [1, 2, 4], atol=1e-12)
    np.testing.assert_allclose(
        g.weights, np.array([[5, 2, 1], [2, 4, 2], [1, 2, 5]]) / 8, atol=1e-15
    )
    # x_2d(0) = 4.5 = x_2(0) with the printed p(0) (erratum 3).
    p0 = np.array([[14, 0, 10], [4, 0, 10], [-4, 0, 10]], float)
    assert g.weights[1] @ p0[:, 0] == pytest.approx(4.5)


def test_fixed_time_bound_corrected_values():
    g = containment_graph(3, 3, PAPER_EDGES)
    # erratum 4: per axis 15.45 s; as printed (sqrt not raised) 10.56 s; stacked 22.63 s.
    assert fixed_time_bound(g.t1, 1.0, 4.0, 2.0, 3.5) == pytest.approx(15.45, abs=0.01)
    assert fixed_time_bound(g.t1, 1.0, 4.0, 2.0, 3.5, n=9) == pytest.approx(22.63, abs=0.01)
    lmin, lmax = 1.0, 4.0
    mu1_printed = 1.0 * 3 ** (-0.5) * lmin**3 * np.sqrt(2 / lmax)
    mu2 = 0.5 * lmin * np.sqrt(2 / lmax)
    assert 2 / mu1_printed + 2 / mu2 == pytest.approx(10.56, abs=0.01)


def _random_containment_edges(rng, n, m):
    """A random graph where every follower is reached from a leader."""
    edges = []
    order = rng.permutation(n) + 1
    edges.append([n + 1 + rng.integers(m), int(order[0]), float(rng.uniform(0.2, 3))])
    for k in range(1, n):  # a random tree over the followers rooted at order[0]
        parent = int(order[rng.integers(k)])
        edges.append([parent, int(order[k]), float(rng.uniform(0.2, 3))])
    for _ in range(rng.integers(0, n)):
        i, j = rng.choice(n, 2, replace=False) + 1
        if not any({e[0], e[1]} == {i, j} for e in edges):
            edges.append([int(i), int(j), float(rng.uniform(0.2, 3))])
    for _ in range(rng.integers(0, 2 * m)):
        edges.append(
            [n + 1 + int(rng.integers(m)), int(rng.integers(n)) + 1, float(rng.uniform(0.2, 3))]
        )
    dedup = {}
    for e in edges:
        dedup.setdefault((e[0], e[1]) if e[0] > n else tuple(sorted(e[:2])), e)
    return list(dedup.values())


def test_random_graphs_containment_weights(rng):
    for _ in range(200):
        n, m = int(rng.integers(1, 9)), int(rng.integers(1, 5))
        g = containment_graph(n, m, _random_containment_edges(rng, n, m))
        assert np.all(g.weights >= -1e-14)
        np.testing.assert_allclose(g.weights.sum(axis=1), 1.0, atol=1e-12)
        np.testing.assert_allclose(g.t1.toarray(), g.t1.toarray().T)
        assert g.lambda_min > 0
        # Independent check: x_d = W p is the fixed point of the follower consensus
        # x_i <- sum_j a_ij x_j / d_i (Jacobi iteration), which converges for this graph.
        p = rng.normal(size=(m, 3))
        a = g.adjacency.toarray()
        x = np.zeros((n, 3))
        deg = a[:n].sum(axis=1)[:, None]
        for _ in range(20000):
            x_new = (a[:n, :n] @ x + a[:n, n:] @ p) / deg
            if np.abs(x_new - x).max() < 1e-13:
                break
            x = x_new
        np.testing.assert_allclose(g.weights @ p, x_new, atol=1e-9)


@pytest.mark.parametrize(
    "edges, message",
    [
        ([[4, 1], [5, 2], [1, 2]], "not reached"),
        ([[4, 1], [5, 2], [6, 1], [1, 2]], "not reached"),
        ([[4, 1], [5, 2], [6, 3], [1, 2, 1.0], [2, 1, 2.0], [2, 3]], "directed follower edge"),
        ([[4, 1], [1, 4]], "leader"),
        ([[4, 1], [1, 1]], "self-loop"),
        ([[4, 1, 0.0]], "weight"),
        ([[4, 9]], "not in 1..6"),
    ],
)
def test_bad_graphs(edges, message):
    with pytest.raises(GraphError, match=message):
        containment_graph(3, 3, edges)


def test_directed_follower_adjacency_rejected():
    a = np.zeros((4, 4))
    a[0, 3] = a[1, 0] = 1.0  # 1 -> 2 only
    a[1, 3] = 1.0
    with pytest.raises(GraphError, match="directed follower edge"):
        graph_from_adjacency(a, 3)


def test_extreme_eigenvalues_of_a_large_team_by_lanczos_equal_lapack():
    """Above DENSE_EIGEN_LIMIT followers lambda_min and lambda_max of T1 come from sparse
    Lanczos (shift-invert for lambda_min): the same values as the full decomposition."""
    import numpy as np

    from safehull.graph.containment import DENSE_EIGEN_LIMIT, extreme_eigenvalues
    from safehull.graph.containment import containment_graph as build
    from safehull.graph.generators import generated_edges

    rng = np.random.default_rng(0)
    n = DENSE_EIGEN_LIMIT + 150
    x = rng.uniform(0, 40, size=(n, 3))
    leaders = np.array([[-5.0, -5, -5], [50, -5, -5], [20, 50, -5], [20, 20, 50]])
    graph = build(n, 4, generated_edges("k_nearest", x, leaders, k=3, leader_links=20), True)
    eig = np.linalg.eigvalsh(graph.t1.toarray())
    lmin, lmax = extreme_eigenvalues(graph.t1)
    assert lmin == pytest.approx(eig[0], rel=1e-9) and lmax == pytest.approx(eig[-1], rel=1e-9)
    assert graph.lambda_min == pytest.approx(eig[0], rel=1e-9)
    # the same values bit for bit on every call (ARPACK's own start vector is random)
    assert all(extreme_eigenvalues(graph.t1) == (lmin, lmax) for _ in range(5))


def test_a_large_scenario_builds_to_the_same_bound_every_time():
    """swarm-1000's fixed-time bound (Lanczos) and the metrics' transient it sets are the
    same float on every build: metrics.json of one scenario does not change between runs."""
    import safehull

    bounds = {safehull.load_scenario("swarm-1000").fto_bound for _ in range(4)}
    assert len(bounds) == 1


def test_large_team_graph_is_sparse_and_its_weights_equal_the_dense_solve():
    """Above DENSE_EIGEN_LIMIT the weights come from a sparse LU of T1: equal to LAPACK's
    dense solve, row-stochastic and non-negative; nothing in the graph is stored dense."""
    from scipy import sparse

    from safehull.graph.containment import DENSE_EIGEN_LIMIT
    from safehull.graph.generators import generated_edges

    rng = np.random.default_rng(3)
    n = DENSE_EIGEN_LIMIT + 200
    x = rng.uniform(0, 40, size=(n, 3))
    leaders = np.array([[-5.0, -5, -5], [50, -5, -5], [20, 50, -5], [20, 20, 50]])
    graph = containment_graph(n, 4, generated_edges("k_nearest", x, leaders, k=4, leader_links=9))
    assert sparse.issparse(graph.adjacency) and sparse.issparse(graph.t1)
    assert graph.t1.nnz < 12 * n  # a few links per follower, not N^2
    dense = -np.linalg.solve(graph.t1.toarray(), graph.t2.toarray())
    np.testing.assert_allclose(graph.weights, dense, atol=1e-12)
    assert graph.weights.min() >= -1e-13
    np.testing.assert_allclose(graph.weights.sum(axis=1), 1.0, atol=1e-12)


def test_large_team_with_an_island_names_the_unreached_followers():
    """Reachability by breadth first search on the sparse graph: a detached pair of
    followers in a 2000-follower chain is named."""
    n = 2000
    edges = [[i, i + 1] for i in range(1, n - 2)] + [[n - 1, n], [n + 1, 1]]
    with pytest.raises(GraphError, match=rf"\[{n - 1}, {n}\] are not reached"):
        containment_graph(n, 1, edges)
