"""Safety margins from logged positions and of a finished run: each follower's margin to
its nearest follower (the recorder's kernel, for a flight's record), every pair's
ellipsoidal distance ||Lambda^-1 x_ij|| (for small teams), and the pairs that came closest
(from the logged nearest-follower margins). Every margin is in metres,
||Lambda^-1 x_ij|| - D_s (:func:`~safehull.control.ecbf.margin_of_barrier`)."""

from __future__ import annotations

import numba as nb
import numpy as np

from safehull.control.ecbf import (
    barrier,
    downwash_metric,
    ellipsoidal_distances,
    margin_of_barrier,
)
from safehull.results.result import Result


@nb.njit(cache=True, forceinline=False)
def _nearest_margin_kernel(x, metric, safe_distance, margin, nearest):
    for s in range(x.shape[0]):
        for i in range(x.shape[1]):
            best, who = np.inf, -1
            for j in range(x.shape[1]):
                if j != i:
                    h = barrier(x[s, i], x[s, j], metric, safe_distance)
                    if h < best:  # a NaN (unknown position) is never the nearest
                        best, who = h, j
            margin[s, i] = margin_of_barrier(best, safe_distance) if who >= 0 else np.inf
            nearest[s, i] = who


def nearest_margins(x: np.ndarray, metric: np.ndarray, safe_distance: float):
    """Each follower's ||Lambda^-1 x_ij|| - D_s to its nearest follower (m), and which
    (0-based), at every sample of positions x (T, N, 3), as the recorder logs them: ties to
    the lower index, inf / -1 where alone or unknown (NaN positions)."""
    x = np.ascontiguousarray(x, dtype=float)
    margin = np.empty(x.shape[:2])
    nearest = np.empty(x.shape[:2], dtype=np.int64)
    _nearest_margin_kernel(x, np.ascontiguousarray(metric, dtype=float), float(safe_distance),
                           margin, nearest)  # fmt: skip
    return margin, nearest


def pair_distances(result: Result) -> tuple[np.ndarray, np.ndarray]:
    """||Lambda^-1 x_ij|| of every follower pair from the logged positions, (T, P), and the
    pairs (P, 2), 1-based. All pairs: for small teams."""
    x = np.ascontiguousarray(result["x"], dtype=float)
    n = x.shape[1]
    i, j = np.triu_indices(n, k=1)
    out = np.zeros((x.shape[0], len(i)))
    metric = downwash_metric(float(result.params.get("downwash_scale", 1.0)))
    ellipsoidal_distances(x, i.astype(np.int64), j.astype(np.int64), metric, out)
    return out, np.stack([i + 1, j + 1], axis=1)


def closest_pairs(result: Result, count: int = 3) -> list[tuple[int, int, float, float]]:
    """The ``count`` follower pairs that came closest (from the logged nearest-follower
    margin): (i, j 1-based, i < j, their smallest margin in m, its time in s)."""
    t = np.asarray(result["t"])
    margin = np.asarray(result["pair_margin"])
    nearest = np.asarray(result["nearest_follower"])
    s, i = np.nonzero(np.isfinite(margin) & (nearest > 0))
    if s.size == 0:
        return []
    a, b = i + 1, nearest[s, i]
    low, high = np.minimum(a, b), np.maximum(a, b)
    value = margin[s, i]
    order = np.lexsort((s, value, high, low))  # per pair: smallest margin, then earliest
    first = np.ones(order.size, dtype=bool)
    first[1:] = (low[order][1:] != low[order][:-1]) | (high[order][1:] != high[order][:-1])
    best = order[first]
    ranked = best[np.lexsort((s[best], value[best]))][:count]
    return [(int(low[k]), int(high[k]), float(value[k]), float(t[s[k]])) for k in ranked]
