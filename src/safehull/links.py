"""The link model's settings, as the scenario derives them and the simulator's delivery
layer (:mod:`safehull.sim.comms`) uses them: one place for the history a delayed link keeps."""

from __future__ import annotations

import math
from typing import NamedTuple


class LinkSettings(NamedTuple):
    """Follower-to-follower links and measurements (a scenario's ``[comms]``), SI units."""

    delay: float = 0.0  # s
    jitter: float = 0.0  # s
    loss: float = 0.0  # probability per receiving link, in [0, 1)
    position_noise: float = 0.0  # m, standard deviation per axis
    velocity_noise: float = 0.0  # m/s
    hold: float = 1.0  # s, how long back the newest message of another is kept

    @property
    def active(self) -> bool:
        """Any delay, loss or noise (else the bus is delivered as it is)."""
        return bool(self.delay > 0 or self.jitter > 0 or self.loss > 0
                    or self.position_noise > 0 or self.velocity_noise > 0)  # fmt: skip


def history_window(delay: float, jitter: float, hold: float, control_dt: float) -> int:
    """Control samples of broadcasts kept: the longest delay plus the hold time, and the
    current sample."""
    return int(math.ceil((delay + jitter + hold) / control_dt - 1e-9)) + 1
