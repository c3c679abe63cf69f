"""Generated graphs for large teams: chain, ring, k nearest, random geometric, or an edge file;
leaders linked by barycentric weights."""

from __future__ import annotations

import numpy as np

from safehull.graph.containment import GraphError

# --- Generated graphs for large teams. ---------------------------------------
GENERATORS = ("chain", "ring", "k_nearest", "random_geometric", "file")


def generated_edges(
    kind: str,
    positions: np.ndarray,
    leader_positions: np.ndarray,
    *,
    k: int = 4,
    radius: float | None = None,
    leader_links: int = 1,
    weight: float = 1.0,
    path=None,
    leader_weights: str = "nearest",
) -> list[list[float]]:
    """Edges ``[from, to, weight]`` (1-based, followers 1..N, leaders N+1..N+M) of a
    generated graph, in O(N log N) (k-d trees).

    Parameters
    ----------
    kind : "chain" (i - i+1 in index order), "ring" (the chain closed), "k_nearest" (each
        follower with its k nearest followers by start position, made undirected),
        "random_geometric" (every pair within ``radius`` m at the start), or "file"
        (``path``: CSV lines ``from,to[,weight]`` in the same numbering; leader links
        included, ``leader_links`` not used)
    positions : (N, 3) the followers' start; leader_positions : (M, 3) the leaders' start
    leader_links : each leader is heard by this many followers, its nearest at the start
        (``leader_weights = "nearest"``)
    weight : a_ij of every generated follower edge (and of the nearest-leader links)
    leader_weights : "nearest", or "barycentric": every follower hears the leaders with
        the barycentric weights (summing to 1, >= 0; non-negative least squares) of its
        start in their hull, so that its x_d starts near its start when the follower
        edges weigh little (``weight`` << 1): large teams keep their spacing

    Follower edges are listed once (i < j): the graph is undirected through
    ``graph.mirror_follower_edges``.

    Raises
    ------
    GraphError
        The file cannot be read or a line is malformed (its number named).
    """
    from scipy.spatial import cKDTree

    if kind == "file":
        return _edges_from_file(path)
    positions = np.asarray(positions, float)
    n = len(positions)
    pairs: set[tuple[int, int]] = set()
    if kind in ("chain", "ring"):
        pairs = {(i, i + 1) for i in range(n - 1)}
        if kind == "ring" and n > 2:
            pairs.add((0, n - 1))
    elif kind == "k_nearest":
        if n > 1:
            kk = min(k, n - 1)
            _, near = cKDTree(positions).query(positions, kk + 1)
            for i in range(n):
                for j in np.atleast_1d(near[i])[1:]:
                    pairs.add((min(i, int(j)), max(i, int(j))))
    elif kind == "random_geometric":
        if radius is None:
            raise GraphError("random_geometric needs radius_m")
        pairs = {(int(a), int(b)) for a, b in cKDTree(positions).query_pairs(radius)}
    else:
        raise GraphError(f"unknown generator {kind!r} (one of {', '.join(GENERATORS)})")
    edges = [[i + 1, j + 1, weight] for i, j in sorted(pairs)]
    if leader_weights == "barycentric":
        return edges + _barycentric_links(positions, np.asarray(leader_positions, float))
    tree = cKDTree(positions)
    for leader, p in enumerate(np.asarray(leader_positions, float)):
        count = min(leader_links, n)
        _, near = tree.query(p, count)
        for f in sorted(int(j) for j in np.atleast_1d(near)):
            edges.append([n + 1 + leader, f + 1, weight])
    return edges


def _barycentric_links(positions, leaders) -> list[list[float]]:
    """Leader links with each follower's barycentric weights in the leaders' hull."""
    from scipy.optimize import nnls

    n, m = len(positions), len(leaders)
    scale = max(1.0, float(np.abs(leaders).max()))
    # rows: sum_L b_L p_L = x (scaled), and 1e3 * sum_L b_L = 1e3
    system = np.vstack([leaders.T / scale, np.full((1, m), 1e3)])
    edges = []
    for i, x in enumerate(positions):
        b, residual = nnls(system, np.append(x / scale, 1e3))
        if residual > 1e-6:
            raise GraphError(
                f"follower {i + 1} starts outside the leaders' hull: no barycentric weights"
            )
        b = b / b.sum()
        for leader in np.nonzero(b > 1e-9)[0]:
            edges.append([n + 1 + int(leader), i + 1, float(b[leader])])
    return edges


def _edges_from_file(path) -> list[list[float]]:
    edges = []
    try:
        lines = open(path, encoding="utf-8").read().splitlines()
    except (OSError, UnicodeDecodeError, TypeError) as exc:
        raise GraphError(f"cannot read the edge file: {exc}") from None
    for number, line in enumerate(lines, start=1):
        text = line.split("#")[0].strip()
        if not text or text.replace(" ", "").lower().startswith("from,"):
            continue
        parts = [p.strip() for p in text.split(",")]
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise GraphError(f"edge file line {number}: not numbers: {line!r}") from None
        if len(values) not in (2, 3) or any(v != int(v) for v in values[:2]):
            raise GraphError(f"edge file line {number}: expected from,to[,weight]: {line!r}")
        edges.append([int(values[0]), int(values[1]), *values[2:]])
    if not edges:
        raise GraphError("the edge file holds no edge")
    return edges
