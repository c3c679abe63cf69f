"""Distances to the leaders' convex hull, vectorised over samples and followers: by projection
for up to three leaders, by Qhull's facets and the nearest boundary triangle for more; and
the containment error."""

from __future__ import annotations

import numpy as np
from scipy.optimize import nnls


def containment_error(x: np.ndarray, x_desired: np.ndarray) -> np.ndarray:
    """||x_i - x_id|| of (21), (T, N) in m."""
    return np.linalg.norm(x - x_desired, axis=-1)


def hull_distance(point: np.ndarray, vertices: np.ndarray) -> float:
    """Euclidean distance from ``point`` (3,) to the convex hull of ``vertices`` (M, 3).

    Solves min ||V^T lam - point|| over the simplex as a non-negative least-squares problem
    with the affine constraint sum(lam) = 1 as a heavily weighted extra row.
    """
    scale = 1.0 + float(np.abs(vertices).max())
    weight = 1e4 * scale
    matrix = np.vstack([vertices.T, weight * np.ones(vertices.shape[0])])
    target = np.concatenate([point, [weight]])
    lam, _ = nnls(matrix, target)
    lam /= lam.sum()
    return float(np.linalg.norm(vertices.T @ lam - point))


def hull_distances(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Distances (K,) from points (K, 3) to the convex hulls of vertices (K, M, 3), m.

    In closed form for M <= 3 (a point, a segment, a triangle: the perpendicular distance
    when the point projects inside the triangle, else the nearest edge), vectorised; by
    :func:`hull_distance` (non-negative least squares) one by one for M > 3.
    """
    points = np.asarray(points, float)
    vertices = np.asarray(vertices, float)
    m = vertices.shape[1]
    if m == 1:
        return np.linalg.norm(points - vertices[:, 0], axis=-1)
    if m == 2:
        return _segment_distances(points, vertices[:, 0], vertices[:, 1])
    if m > 3:
        return np.array([hull_distance(p, v) for p, v in zip(points, vertices, strict=True)])
    a, b, c = vertices[:, 0], vertices[:, 1], vertices[:, 2]
    edges = np.minimum.reduce([_segment_distances(points, a, b), _segment_distances(points, b, c),
                               _segment_distances(points, c, a)])  # fmt: skip
    normal = np.cross(b - a, c - a)
    area2 = np.einsum("ki,ki->k", normal, normal)
    scale = np.maximum.reduce([np.einsum("ki,ki->k", e, e) for e in (b - a, c - a, c - b)])
    flat = area2 > 1e-24 * np.maximum(scale, 1e-300) ** 2  # not collinear
    out = edges.copy()
    if flat.any():
        n, p, a_, b_, c_ = normal[flat], points[flat], a[flat], b[flat], c[flat]
        # barycentric signs: the projection is inside when it is on the inner side of all
        inside = np.ones(len(p), dtype=bool)
        for u, v in ((a_, b_), (b_, c_), (c_, a_)):
            inside &= np.einsum("ki,ki->k", np.cross(v - u, p - u), n) >= 0.0
        plane = np.abs(np.einsum("ki,ki->k", p - a_, n)) / np.sqrt(area2[flat])
        out[np.nonzero(flat)[0][inside]] = plane[inside]
    return out


def distances_to_hull(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Distances (K,) from points (K, 3) to the convex hull of one set of vertices (M, 3), m.

    Exact and vectorised for any M: points inside the polytope (on the inner side of every
    facet plane of Qhull's hull) are at 0; the others at the smallest distance to a
    boundary triangle (closed form, :func:`hull_distances` with M = 3). A flat set of
    leaders is its polygon (a fan of triangles), a collinear one its segment.
    """
    from scipy.spatial import ConvexHull, QhullError

    points = np.asarray(points, float)
    vertices = np.unique(np.asarray(vertices, float), axis=0)
    k = len(points)
    if len(vertices) <= 3:
        return hull_distances(points, np.broadcast_to(vertices, (k, *vertices.shape)))
    out = np.zeros(k)
    try:
        hull = ConvexHull(vertices)
    except QhullError:  # coplanar or collinear: the polygon (a fan) or the segment
        center = vertices.mean(axis=0)
        _, sv, vt = np.linalg.svd(vertices - center)
        if sv[1] <= 1e-9 * max(1.0, sv[0]):
            s = (vertices - center) @ vt[0]
            ends = vertices[[int(np.argmin(s)), int(np.argmax(s))]]
            return _segment_distances(points, np.broadcast_to(ends[0], points.shape),
                                      np.broadcast_to(ends[1], points.shape))  # fmt: skip
        plane = (vertices - center) @ vt[:2].T
        ring = vertices[ConvexHull(plane).vertices]
        triangles = np.stack([np.broadcast_to(ring[0], ring[1:-1].shape), ring[1:-1], ring[2:]],
                             axis=1)  # fmt: skip
        return _nearest_triangle(points, np.broadcast_to(triangles, (k, *triangles.shape)))
    scale = np.array([1.0 + float(np.abs(vertices).max())])
    _, which, d = _outside_hulls(points[None], vertices[hull.simplices][None],
                                 hull.equations[None], scale)  # fmt: skip
    out[which] = d
    return out


def _outside_hulls(points, triangles, planes, scale):
    """Points (G, N, 3) against G polytopes given by their boundary triangles (G, F, 3, 3),
    facet planes (G, F, 4) (Qhull's outward equations) and sizes (G,): the points outside
    (beyond a facet plane by more than 1e-12 of the size) as indices (g, n), with their
    distances to the boundary, m."""
    signed = np.einsum("gnk,gfk->gnf", points, planes[:, :, :3]) + planes[:, None, :, 3]
    g_out, n_out = np.nonzero(signed.max(axis=2) > 1e-12 * scale[:, None])
    return g_out, n_out, _nearest_triangle(points[g_out, n_out], triangles[g_out])


def _nearest_triangle(points, triangles) -> np.ndarray:
    """Distances (K,) from points (K, 3) to the nearest of their own triangles (K, F, 3, 3)."""
    k, f = triangles.shape[0], triangles.shape[1]
    if k == 0:
        return np.zeros(0)
    d = hull_distances(np.repeat(points, f, axis=0), triangles.reshape(k * f, 3, 3))
    return d.reshape(k, f).min(axis=1)


def _segment_distances(p, a, b) -> np.ndarray:
    d = b - a
    length2 = np.einsum("ki,ki->k", d, d)
    s = np.where(length2 > 0, np.einsum("ki,ki->k", p - a, d) / np.where(length2 > 0, length2, 1),
                 0.0)  # fmt: skip
    s = np.clip(s, 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * d), axis=-1)


def largest_hull_distance(x: np.ndarray, leaders: np.ndarray) -> float:
    """max over samples and followers of the distance from x (S, N, 3) to the hull of that
    sample's leaders (S, M, 3), m, vectorised over samples (a call per sample cost a 100 s
    paper run ~0.7 s of Python): for M <= 3 in closed form; for more, Qhull's facets per
    sample, then the inside test and the nearest boundary triangle for all samples with
    the same number of facets at once (as :func:`distances_to_hull`, which a flat or
    collinear set of leaders still takes)."""
    from scipy.spatial import ConvexHull, QhullError

    samples, n = x.shape[0], x.shape[1]
    if leaders.shape[1] <= 3:
        vertices = np.repeat(leaders, n, axis=0)  # (S N, M, 3), sample-major like x
        return float(hull_distances(x.reshape(samples * n, 3), vertices).max(initial=0.0))
    best = 0.0
    by_facets: dict[int, list] = {}
    for s in range(samples):
        vertices = leaders[s]  # Qhull leaves a repeated leader out by itself
        try:
            hull = ConvexHull(vertices)
        except (QhullError, ValueError):
            best = max(best, float(distances_to_hull(x[s], leaders[s]).max(initial=0.0)))
            continue
        scale = 1.0 + float(np.abs(vertices).max())
        by_facets.setdefault(len(hull.simplices), []).append(
            (s, vertices[hull.simplices], hull.equations, scale)
        )
    for facets, group in by_facets.items():
        # blocks of samples of about 2e6 (point, facet) pairs each: bounded memory
        step = max(1, 2_000_000 // max(1, n * facets))
        for b in range(0, len(group), step):
            part = group[b : b + step]
            _, _, d = _outside_hulls(x[[g[0] for g in part]], np.stack([g[1] for g in part]),
                                     np.stack([g[2] for g in part]),
                                     np.array([g[3] for g in part]))  # fmt: skip
            best = max(best, float(d.max(initial=0.0)))
    return best
