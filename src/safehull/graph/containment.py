"""Communication graph of the team (paper Sec. 2.5).

Nodes are numbered as in the paper: followers 1..N, leaders N+1..N+M. Internally
follower ``i`` is row ``i - 1``. An edge ``j -> i`` means node ``i`` receives from
node ``j`` (``a_ij > 0``). Leaders only send; the follower part is undirected.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import sparse


class GraphError(ValueError):
    """The edge list does not describe a containment graph the paper's theory covers."""


@dataclass(frozen=True)
class ContainmentGraph:
    """Laplacian blocks and derived quantities of a containment graph.

    The matrices are sparse (CSR arrays; ``.toarray()`` for a dense copy): a large team
    has a few links per follower, and nothing here is O(N^2).

    Attributes
    ----------
    adjacency : (N+M, N+M) sparse array
        ``adjacency[i, j] = a_ij``, the weight with which node i hears node j.
    n_followers, n_leaders : int
    t1 : (N, N) sparse array
        Follower block T1 of the Laplacian (symmetric positive definite).
    t2 : (N, M) sparse array
        Follower-to-leader block T2.
    weights : (N, M) ndarray
        Containment weights ``-T1^-1 T2`` (9), (22): row i gives follower i's
        desired position as a convex combination of the leaders.
    lambda_min, lambda_max : float
        Extreme eigenvalues of T1.
    """

    adjacency: sparse.csr_array
    n_followers: int
    n_leaders: int
    t1: sparse.csr_array
    t2: sparse.csr_array
    weights: np.ndarray
    lambda_min: float
    lambda_max: float

    @property
    def follower_adjacency(self) -> np.ndarray:
        """(N, N) weights among followers, dense (for small teams and tests)."""
        n = self.n_followers
        return self.adjacency[:n, :n].toarray()

    @property
    def leader_adjacency(self) -> np.ndarray:
        """(N, M) weights from leaders to followers, dense."""
        n = self.n_followers
        return self.adjacency[:n, n:].toarray()


def _node_number(k: int, name: str, node, n: int, m: int) -> int:
    """1-based node number of an edge end: followers 1..N, leaders N+1..N+M, or a leader by
    name "L1".."LM" (independent of N: adding a follower renumbers no leader edge)."""
    size = n + m
    if isinstance(node, str):
        label = node.strip()
        if label[:1] in ("L", "l") and label[1:].isdigit() and 1 <= int(label[1:]) <= m:
            return n + int(label[1:])
        raise GraphError(f"edges[{k}]: node '{name}' = '{node}' is not a leader L1..L{m}")
    if int(node) != node or not 1 <= node <= size:
        raise GraphError(f"edges[{k}]: node '{name}' = {node} is not in 1..{size} (or L1..L{m})")
    return int(node)


def adjacency_matrix(
    n_followers: int,
    n_leaders: int,
    edges: Sequence[Sequence[float]],
    mirror_follower_edges: bool = True,
) -> sparse.csr_array:
    """Adjacency matrix from an edge list in the paper's 1-based numbering.

    Parameters
    ----------
    n_followers, n_leaders : int
    edges : sequence of ``(from, to)`` or ``(from, to, weight)``
        ``to`` receives from ``from``. Weights default to 1 and must be > 0.
    mirror_follower_edges : bool
        If True a follower-follower edge ``j -> i`` also adds ``i -> j`` (the
        follower graph is undirected); a reverse entry with another weight is an error.

    Returns
    -------
    (N+M, N+M) sparse CSR array with ``A[i, j] = a_ij`` (sparse: a generated graph of a
    large team has a few links per follower).

    Raises
    ------
    GraphError
        With the offending entry's index and the reason.
    """
    n, m = n_followers, n_leaders
    size = n + m
    entries: dict[tuple[int, int], float] = {}
    for k, edge in enumerate(edges):
        if len(edge) not in (2, 3):
            raise GraphError(f"edges[{k}]: expected [from, to] or [from, to, weight], got {edge}")
        src, dst = (_node_number(k, name, edge[i], n, m) for i, name in ((0, "from"), (1, "to")))
        if isinstance(edge[2] if len(edge) == 3 else 1.0, str):
            raise GraphError(f"edges[{k}]: the weight must be a number")
        weight = float(edge[2]) if len(edge) == 3 else 1.0
        if not (np.isfinite(weight) and weight > 0):
            raise GraphError(f"edges[{k}]: weight must be finite and > 0, got {weight}")
        if src == dst:
            raise GraphError(f"edges[{k}]: self-loop on node {src}")
        if dst > n:
            raise GraphError(f"edges[{k}]: node {dst} is a leader; leaders only send (Sec. 2.5)")
        i, j = dst - 1, src - 1
        mirrored = mirror_follower_edges and src <= n
        if mirrored and entries.get((j, i), weight) != weight:
            raise GraphError(
                f"edges[{k}]: directed follower edge: {src}->{dst} has weight {weight} but "
                f"{dst}->{src} has {entries[(j, i)]}; the follower graph is undirected"
            )
        if entries.get((i, j), weight) != weight:
            raise GraphError(f"edges[{k}]: edge {src}->{dst} given twice with different weights")
        entries[(i, j)] = weight
        if mirrored:
            entries[(j, i)] = weight
    return _csr(entries, size)


def _csr(entries: dict[tuple[int, int], float], size: int) -> sparse.csr_array:
    rows = np.fromiter((i for i, _ in entries), np.int64, len(entries))
    cols = np.fromiter((j for _, j in entries), np.int64, len(entries))
    values = np.fromiter(entries.values(), float, len(entries))
    out = sparse.csr_array((values, (rows, cols)), shape=(size, size))
    out.sort_indices()
    return out


def laplacian_blocks(
    adjacency, n_followers: int
) -> tuple[sparse.csr_array, sparse.csr_array]:  # fmt: skip
    """Follower rows of the Laplacian L = D - A, split as [T1 T2] (Sec. 2.5).

    Parameters
    ----------
    adjacency : (N+M, N+M) array or sparse array
    n_followers : int

    Returns
    -------
    t1 : (N, N) sparse CSR array
    t2 : (N, M) sparse CSR array
    """
    adjacency = sparse.csr_array(adjacency)
    n = n_followers
    rows = adjacency[:n]
    degree = np.asarray(rows.sum(axis=1)).ravel()
    t1 = sparse.csr_array(sparse.diags_array(degree) - rows[:, :n])
    t2 = sparse.csr_array(-rows[:, n:])
    for block in (t1, t2):
        block.eliminate_zeros()
        block.sort_indices()
    return t1, t2


def unreachable_followers(adjacency, n_followers: int) -> list[int]:
    """Followers (1-based) with no directed path from any leader (breadth first from every
    leader along j -> i for a_ij > 0: O(N + E))."""
    from scipy.sparse.csgraph import breadth_first_order

    hears = sparse.csr_array(sparse.csr_array(adjacency).T)  # row j: who hears node j
    size = hears.shape[0]
    reached = np.zeros(size, dtype=bool)
    for leader in range(n_followers, size):
        if not reached[leader]:
            order = breadth_first_order(hears, leader, directed=True, return_predecessors=False)
            reached[order] = True
    return [i + 1 for i in range(n_followers) if not reached[i]]


def containment_weights(t1, t2) -> np.ndarray:
    """Containment weights ``-T1^{-1} T2`` of (9) and (22), shape (N, M), dense.

    Row i holds k_ij of (6): non-negative, summing to one. Small teams by LAPACK; above
    DENSE_EIGEN_LIMIT followers by a sparse LU of T1 (SuperLU), M right-hand sides.
    """
    n = t1.shape[0]
    rhs = -(t2.toarray() if sparse.issparse(t2) else np.asarray(t2, float))
    if n <= DENSE_EIGEN_LIMIT or not sparse.issparse(t1):
        dense = t1.toarray() if sparse.issparse(t1) else np.asarray(t1, float)
        return np.linalg.solve(dense, rhs)
    from scipy.sparse.linalg import splu

    return splu(sparse.csc_matrix(t1)).solve(rhs)


#: Above this many followers T1 is handled sparse: extreme eigenvalues from Lanczos and
#: the containment weights from a sparse LU.
DENSE_EIGEN_LIMIT = 300
#: The seed of Lanczos' start vector (the same eigenvalues, bit for bit, every run).
LANCZOS_SEED = 20240601


def extreme_eigenvalues(t1) -> tuple[float, float]:
    """(lambda_min, lambda_max) of the symmetric T1 (dense or sparse): all eigenvalues
    (LAPACK) for small teams; for large ones Lanczos on the sparse matrix (ARPACK;
    lambda_min by shift-invert about 0, T1 being positive definite when the graph is
    valid), to ~1e-10 relative, from a fixed start vector: ARPACK's own is random, which
    moved the bound (and every metric it sets) in its last digits from one run of the same
    scenario to the next. The start is pseudo-random, not ones: a lattice's top eigenvector
    alternates in sign and can be orthogonal to ones."""
    n = t1.shape[0]
    if n <= DENSE_EIGEN_LIMIT:
        eig = np.linalg.eigvalsh(t1.toarray() if sparse.issparse(t1) else t1)
        return float(eig[0]), float(eig[-1])
    from scipy.sparse.linalg import eigsh

    matrix = sparse.csc_matrix(t1)
    start = np.random.default_rng(LANCZOS_SEED).standard_normal(n)
    lmax = float(eigsh(matrix, k=1, which="LA", v0=start, return_eigenvectors=False,
                       tol=1e-12)[0])  # fmt: skip
    try:
        lmin = float(eigsh(matrix, k=1, sigma=0.0, which="LM", v0=start,
                           return_eigenvectors=False, tol=1e-12)[0])  # fmt: skip
    except RuntimeError:  # singular: T1 not positive definite
        lmin = 0.0
    return lmin, lmax


def fixed_time_bound(
    t1: np.ndarray, k1: float, k2: float, exponent: float, r_bar: float, n: int | None = None
) -> float:
    """Settling-time bound T2 of the fixed-time observer, (31)-(34) corrected (erratum 4).

    ``mu1 = k1 n^((1-a)/2) (lambda_min sqrt(2/lambda_max))^(a+1)``,
    ``mu2 = (k2 - r_bar) lambda_min sqrt(2/lambda_max)``,
    ``T2 = 2/(mu1 (a-1)) + 2/mu2``.

    Parameters
    ----------
    t1 : (N, N) ndarray
    k1, k2, exponent : float
        FTO gains k1, k2 and exponent a of (24); requires k2 > r_bar, a > 1.
    r_bar : float
        Bound on the leaders' accelerations, m/s^2.
    n : int, optional
        Length of the error vector the Lemma 2.6 step is applied to. The per-axis
        analysis (default, n = N) is the tight one: the observer is decoupled per axis.

    Returns
    -------
    float
        Bound in seconds.
    """
    lmin, lmax = extreme_eigenvalues(t1)
    n = t1.shape[0] if n is None else n
    root = lmin * np.sqrt(2.0 / lmax)
    mu1 = k1 * n ** ((1.0 - exponent) / 2.0) * root ** (exponent + 1.0)
    mu2 = (k2 - r_bar) * root
    return float(2.0 / (mu1 * (exponent - 1.0)) + 2.0 / mu2)


def containment_graph(
    n_followers: int,
    n_leaders: int,
    edges: Sequence[Sequence[float]],
    mirror_follower_edges: bool = True,
) -> ContainmentGraph:
    """Build and check the containment graph of a team.

    Checks that each follower is reached from some leader, that the follower part is
    undirected and that T1 is symmetric positive definite.

    Raises
    ------
    GraphError
    """
    adjacency = adjacency_matrix(n_followers, n_leaders, edges, mirror_follower_edges)
    return graph_from_adjacency(adjacency, n_followers)


def graph_from_adjacency(adjacency, n_followers: int) -> ContainmentGraph:
    """Check an adjacency matrix (dense or sparse) and derive the blocks (see
    :func:`containment_graph`). O(N + E) apart from the weights' sparse LU."""
    adjacency = sparse.csr_array(adjacency, dtype=float)
    adjacency.sum_duplicates()
    adjacency.sort_indices()
    n = n_followers
    m = adjacency.shape[0] - n
    if m < 1:
        raise GraphError("the team needs at least one leader")
    if np.any(adjacency.data < 0) or np.any(adjacency.diagonal() != 0):
        raise GraphError("adjacency weights must be >= 0 with an empty diagonal")
    if adjacency[n:].count_nonzero():
        raise GraphError("leaders only send: the leader rows of the adjacency must be zero")
    ff = adjacency[:n, :n]
    mismatch = sparse.coo_array(ff - ff.T)
    mismatch.eliminate_zeros()
    if mismatch.nnz:
        order = np.lexsort((mismatch.col, mismatch.row))[0]
        i, j = int(mismatch.row[order]), int(mismatch.col[order])
        raise GraphError(
            f"directed follower edge {j + 1}->{i + 1} (weight {ff[i, j]}) without a matching "
            f"{i + 1}->{j + 1}; the follower graph must be undirected (Sec. 2.5)"
        )
    lost = unreachable_followers(adjacency, n)
    if lost:
        shown = lost if len(lost) <= 20 else [*lost[:20], f"... {len(lost) - 20} more"]
        raise GraphError(f"follower(s) {shown} are not reached from any leader")
    t1, t2 = laplacian_blocks(adjacency, n)
    eig = extreme_eigenvalues(t1)
    if eig[0] <= 1e-12 * max(1.0, eig[-1]):
        raise GraphError(f"T1 is not positive definite (lambda_min = {eig[0]:.3g})")
    weights = containment_weights(t1, t2)
    weights[np.abs(weights) < 1e-15] = 0.0
    return ContainmentGraph(
        adjacency=adjacency,
        n_followers=n,
        n_leaders=m,
        t1=t1,
        t2=t2,
        weights=weights,
        lambda_min=float(eig[0]),
        lambda_max=float(eig[-1]),
    )
