"""Who senses whom: the followers within a sensing radius, found with a uniform grid.

A follower gets an ECBF pair row (56)-(60) only for the followers its sensors see: those
within ``sensing_radius`` in the ellipsoid's metric, ||Lambda^-1 (x_i - x_j)|| <= R. The
simulator plays the sensors: every control period it lists each follower's candidates
with a cell list (a uniform grid of cells of side R in the scaled coordinates
Lambda^-1 x, so that only the 27 cells around a follower can hold its candidates), in
O(N log N) time (one sort; O(N) for the rest) instead of O(N^2), as CSR lists with
ascending j. The law then makes its rows in that order; with the same test as the law,
the rows (hence the commands) are those of the all-pairs engine bit for bit.

With R = inf every follower senses every other (:func:`safehull.control.team.all_others`).

When is a radius safe? (:func:`radius_needed`; docs/implementation-notes.md.) A pair gets
its row at the first list that has it, so R must leave the filter able to act from there.
With every follower's speed at most v_bar and its acceleration at most a_bar, the pair's
||Lambda^-1 v_ij|| <= w = 2 lambda v_bar and ||Lambda^-1 a_ij|| <= 2 lambda a_bar
(lambda = the largest entry of Lambda^-1). The ECBF keeps {h >= 0, h_dot + p h >= 0}
invariant (p: the faster pole, as in the safe-start check), and h_dot >= -2 d w at metric
distance d, so a pair is inside that set whenever p (d^2 - D_s^2) >= 2 d w, i.e. for
d >= d_in = (w + sqrt(w^2 + p^2 D_s^2)) / p. A pair just outside R at one list is at least
R - w T - lambda a_bar T^2 away at the next (T the control period). Hence
R >= d_in + w T + lambda a_bar T^2 suffices. The scenario gives v_bar
(``safety.sensing_max_speed_m_s``); the run counts the control periods in which a follower
went faster (``sensing_speed_exceeded_ticks``): then the radius no longer guarantees.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from safehull.control.ecbf import barrier


@nb.njit(cache=True, forceinline=False)
def _heap_sort_by_key(order, keys):
    """Sort ``order`` (indices into keys) by keys[order], ascending, in place, allocating
    nothing (the compiled loop runs without reference counting)."""
    n = order.shape[0]
    for root in range(n // 2 - 1, -1, -1):
        _sift_down(order, keys, root, n)
    for end in range(n - 1, 0, -1):
        order[0], order[end] = order[end], order[0]
        _sift_down(order, keys, 0, end)


@nb.njit(cache=True, inline="always")
def _sift_down(order, keys, root, end):
    while True:
        child = 2 * root + 1
        if child >= end:
            return
        if child + 1 < end and keys[order[child + 1]] > keys[order[child]]:
            child += 1
        if keys[order[root]] >= keys[order[child]]:
            return
        order[root], order[child] = order[child], order[root]
        root = child


@nb.njit(cache=True, inline="always")
def _first_at_least(sorted_keys, key):
    lo, hi = 0, sorted_keys.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if sorted_keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    return lo


@nb.njit(cache=True, forceinline=False)
def grid_candidates(x, metric, radius, ptr, index, cells, keys, order, sorted_keys):
    """Each follower's sensing candidates within ``radius``, as CSR, in O(N log N) (one sort
    of the cell keys; each follower then looks in its 27 cells). Allocates nothing.

    Parameters
    ----------
    x : (N, 3) positions, m
    metric : (3,) diag (Lambda^-1)^2
    radius : R > 0 (finite), in ||Lambda^-1 x_ij||, m
    ptr : (N + 1,) int64, receives the row pointers
    index : (C,) int64, receives the candidates, ascending within each row
    cells : (N, 3), keys, order, sorted_keys : (N,) int64 scratch

    Returns
    -------
    int : the number of entries the lists need; more than C means ``index`` was too small
        and the rows were cut (the last rows hold fewer than they should)
    """
    n = x.shape[0]
    capacity = index.shape[0]
    radius2 = radius * radius
    s0, s1, s2 = np.sqrt(metric[0]), np.sqrt(metric[1]), np.sqrt(metric[2])
    low0 = low1 = low2 = np.inf
    high0 = high1 = high2 = -np.inf
    for i in range(n):
        if np.isfinite(x[i, 0]) and np.isfinite(x[i, 1]) and np.isfinite(x[i, 2]):
            y0, y1, y2 = x[i, 0] * s0, x[i, 1] * s1, x[i, 2] * s2
            low0, high0 = min(low0, y0), max(high0, y0)
            low1, high1 = min(low1, y1), max(high1, y1)
            low2, high2 = min(low2, y2), max(high2, y2)
    # cells of side >= R keep every candidate within one cell of its follower; at most
    # 2^20 a side keeps the keys far from overflowing for any spread of positions
    side = radius
    if high0 >= low0:
        side = max(side, (high0 - low0) / 2.0**20, (high1 - low1) / 2.0**20,
                   (high2 - low2) / 2.0**20)  # fmt: skip
    span0 = span1 = span2 = 1
    for i in range(n):
        if np.isfinite(x[i, 0]) and np.isfinite(x[i, 1]) and np.isfinite(x[i, 2]):
            cells[i, 0] = np.int64(np.floor((x[i, 0] * s0 - low0) / side))
            cells[i, 1] = np.int64(np.floor((x[i, 1] * s1 - low1) / side))
            cells[i, 2] = np.int64(np.floor((x[i, 2] * s2 - low2) / side))
            span0 = max(span0, cells[i, 0] + 1)
            span1 = max(span1, cells[i, 1] + 1)
            span2 = max(span2, cells[i, 2] + 1)
        else:  # a non-finite position is sensed by nobody and senses nobody
            cells[i, 0] = -1
    for i in range(n):
        if cells[i, 0] < 0:
            keys[i] = -1
        else:
            keys[i] = (cells[i, 0] * span1 + cells[i, 1]) * span2 + cells[i, 2]
        order[i] = i
    _heap_sort_by_key(order, keys)
    for p in range(n):
        sorted_keys[p] = keys[order[p]]
    total = 0
    ptr[0] = 0
    for i in range(n):
        start = total
        if cells[i, 0] < 0:
            ptr[i + 1] = min(total, capacity)
            continue
        for d0 in range(-1, 2):
            c0 = cells[i, 0] + d0
            if c0 < 0 or c0 >= span0:
                continue
            for d1 in range(-1, 2):
                c1 = cells[i, 1] + d1
                if c1 < 0 or c1 >= span1:
                    continue
                for d2 in range(-1, 2):
                    c2 = cells[i, 2] + d2
                    if c2 < 0 or c2 >= span2:
                        continue
                    key = (c0 * span1 + c1) * span2 + c2
                    p = _first_at_least(sorted_keys, key)
                    while p < n and sorted_keys[p] == key:
                        j = order[p]
                        p += 1
                        # the law's own test (follower_law skips ``> R^2``)
                        if j == i or barrier(x[i], x[j], metric, 0.0) > radius2:
                            continue
                        if total < capacity:
                            # insertion into the row, ascending j
                            q = total
                            while q > start and index[q - 1] > j:
                                index[q] = index[q - 1]
                                q -= 1
                            index[q] = j
                        total += 1
        ptr[i + 1] = min(total, capacity)
    return total


#: Verlet skin as a fraction of the radius: lists hold the followers within R (1 + SKIN)
#: and are rebuilt only once some follower has moved SKIN R / 2 since the last build.
SKIN = 0.15


@nb.njit(cache=True, forceinline=False)
def refresh_candidates(x, metric, radius, skin, anchor, state, ptr, index, cells, keys, order,
                       sorted_keys):  # fmt: skip
    """Verlet lists: each follower's candidates within ``radius + skin``, rebuilt (with
    :func:`grid_candidates`) only when some follower has moved more than skin / 2 (in the
    metric) since the last build; until then they hold every pair within ``radius``
    (the triangle inequality), and the law's own test drops the others.

    anchor : (N, 3) positions at the last build; state : (3,) int64 [built, entries
    needed at the last build, builds]. Returns the entries needed (see grid_candidates).
    """
    if state[0] == 1 and not moved_since_build(x, metric, skin, anchor, 0, x.shape[0]):
        return state[1]
    return rebuild_candidates(x, metric, radius, skin, anchor, state, ptr, index, cells, keys,
                              order, sorted_keys)  # fmt: skip


@nb.njit(cache=True, forceinline=False)
def moved_since_build(x, metric, skin, anchor, first, last):
    """Whether one of followers first <= i < last has moved more than skin / 2 (in the
    metric) since the lists were built (a thread's block: sim.crew ORs the blocks')."""
    half2 = 0.25 * skin * skin
    for i in range(first, last):
        if not barrier(x[i], anchor[i], metric, 0.0) <= half2:
            return True
    return False


@nb.njit(cache=True, forceinline=False)
def rebuild_candidates(x, metric, radius, skin, anchor, state, ptr, index, cells, keys, order,
                       sorted_keys):  # fmt: skip
    """The lists of :func:`refresh_candidates` built afresh from x; returns the entries
    needed."""
    needed = grid_candidates(x, metric, radius + skin, ptr, index, cells, keys, order,
                             sorted_keys)  # fmt: skip
    for i in range(x.shape[0]):
        for k in range(3):
            anchor[i, k] = x[i, k]
    state[0] = 1
    state[1] = needed
    state[2] += 1
    return needed


def radius_needed(max_speed, max_accel, metric, safe_distance, pole, period) -> float:
    """The smallest safe sensing radius R (m, in ||Lambda^-1 x_ij||; module docstring).

    Parameters
    ----------
    max_speed : v_bar, every follower's speed bound, m/s
    max_accel : a_bar, every follower's acceleration bound, m/s^2
    metric : (3,) diag (Lambda^-1)^2; safe_distance : D_s, m
    pole : p > 0, the faster ECBF pole's magnitude, 1/s; period : T, the control period, s
    """
    lam = float(np.sqrt(np.max(metric)))
    w = 2.0 * lam * max_speed
    entry = (w + np.sqrt(w * w + (pole * safe_distance) ** 2)) / pole
    return float(entry + w * period + lam * max_accel * period**2)


@nb.njit(cache=True, forceinline=False)
def fastest_speed(v):
    """max_i ||v_i|| of (N, 3) velocities, m/s."""
    best = 0.0
    for i in range(v.shape[0]):
        s = np.sqrt(v[i, 0] ** 2 + v[i, 1] ** 2 + v[i, 2] ** 2)
        if not s <= best:
            best = s
    return best


def brute_force_candidates(x, metric, radius):
    """The same lists by checking every pair (for tests): CSR (ptr, index)."""
    x = np.asarray(x, float)
    metric = np.asarray(metric, float)
    n = len(x)
    ptr, index = [0], []
    finite = np.all(np.isfinite(x), axis=1)
    others = np.arange(n)
    for i in range(n):
        d = x[i] - x
        # summed in the order of the law's barrier (48), from -0.0, so that ties agree
        h = -0.0 + metric[0] * d[:, 0] ** 2
        h = h + metric[1] * d[:, 1] ** 2
        h = h + metric[2] * d[:, 2] ** 2
        keep = (h <= radius * radius) & finite & (others != i) if finite[i] else others < 0
        index.extend(np.flatnonzero(keep).tolist())
        ptr.append(len(index))
    return np.array(ptr, dtype=np.int64), np.array(index, dtype=np.int64)
