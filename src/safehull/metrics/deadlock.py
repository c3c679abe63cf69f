"""What the followers' deadlock states (control.deadlock) say at the end of a run."""

from __future__ import annotations

import numpy as np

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
