"""What the followers' deadlock states (control.deadlock) say at the end of a run."""

from __future__ import annotations

import numpy as np

from safehull.control.barriers import static_h_hdot
from safehull.control.deadlock import ESCAPE_LEFT, ESCAPES, STALLED_FOR, STALLED_TOTAL


def deadlock_metrics(escape) -> dict:
    """Stalls detected (``deadlocks_detected``, once per stall), follower-seconds stalled
    (``stalled_time_s``) and who is still stalled or escaping at the end
    (``stalled_at_end``, 1-based), from the (N, ESCAPE_WIDTH) deadlock states."""
    escape = np.asarray(escape, float)
    held = (escape[:, STALLED_FOR] > 0.0) | (escape[:, ESCAPE_LEFT] > 0.0)
    return {
        "deadlocks_detected": int(escape[:, ESCAPES].sum()),
        "stalled_time_s": float(escape[:, STALLED_TOTAL].sum()),
        "stalled_at_end": [int(i) + 1 for i in np.flatnonzero(held)],
    }


def unreachable_goals(stalled, x, x_desired, barriers, metric, safe_distance,
                      resting=None) -> list[int]:  # fmt: skip
    """Of the ``stalled`` followers (0-based), those whose goal no command could reach: its
    x_d inside a wall's or an obstacle's keep-out (the barrier h(x_d) < 0, (48) with the
    barrier's own D_s), closer than ``safe_distance`` (in Lambda^-1) to another follower's
    x_d (two such goals cannot both be reached: the formation asks for less than the rows
    keep), or within it of a follower whose own goal is unreachable and which rests where
    it is (repeated until none is added). Such a stall is the scenario's, not a deadlock
    of the filter.

    A follower that rests at its out-of-reach goal's edge blocks the others whether or not
    its own stall was flagged (the detector also wants the filter to take its nominal
    command away, which a follower held by its own keep-out row alone may not show):
    ``resting`` marks who rests at the end.

    Parameters
    ----------
    stalled : iterable of int; x, x_desired : (N, 3) final positions and goals, m
    barriers : (K, STATIC_WIDTH) the static barrier table; metric : (3,) diag (Lambda^-1)^2
    safe_distance : the distance the pair rows keep (D_s, plus the braking buffer B7), m
    resting : (N,) bool, optional: who rests at the end (slower than the deadlock
        detector's speed); the stalled ones when not given
    """
    point, rate, zero = np.zeros(3), np.zeros(3), np.zeros(3)
    left = {int(i) for i in stalled}
    root = np.sqrt(metric)

    def out_of_reach(i):
        z = np.linalg.norm(root * (x_desired - x_desired[i]), axis=1)
        z[i] = np.inf
        return bool((z < safe_distance).any()) or any(
            static_h_hdot(b, x_desired[i], zero, point, rate)[0] < 0.0 for b in barriers
        )

    blocked = {i for i in left if out_of_reach(i)}
    others = set() if resting is None else set(np.flatnonzero(resting).tolist()) - left
    blockers = blocked | {i for i in others if out_of_reach(i)}
    grown = True
    while grown:
        grown = False
        at = x[sorted(blockers)]
        for i in sorted(left - blocked):
            z = root * (at - x_desired[i])
            if len(z) and (np.linalg.norm(z, axis=1) < safe_distance).any():
                blocked.add(i)
                blockers.add(i)
                grown = True
    return sorted(blocked)
