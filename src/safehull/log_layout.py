"""How big a run's record is: one formula for the simulator's log (its streaming buffer),
the scenario's budget check and the decision to stream the result to disk."""

from __future__ import annotations

#: Bytes per follower of one sample of the simulator's log (``sim.recorder.SimLog``):
#: x, v, u, u_nominal, delta_hat, v_hat_d (3 each), R (9), thrust, the nearest pair, wall
#: and obstacle margins (float64), the nearest follower (int64), and two flags (modified,
#: infeasible).
LOG_BYTES_PER_FOLLOWER = 8 * (6 * 3 + 9 + 1 + 3 + 1) + 2

#: ... of a result's arrays: the log and what the result derives from it (a, x_d, v_d and
#: the true Delta, 3 each).
RESULT_BYTES_PER_FOLLOWER = LOG_BYTES_PER_FOLLOWER + 8 * 4 * 3

#: Bytes of one sample's time stamp.
TIME_BYTES = 8


def log_samples(steps: int, log_every: int) -> int:
    """Samples of a whole run's log: step 0, every ``log_every`` steps, and the last's."""
    return int(steps) // int(log_every) + 1
