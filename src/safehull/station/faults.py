"""Degraded links for tests and studies: a delay with jitter, a loss rate, and a cut.

The simulated vehicle's radio and the followers' peer link both pass their messages
through a :class:`DelayLine`, so the same faults mean the same thing on both.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np


@dataclass
class LinkFaults:
    """Degradations of one link, each direction alike.

    delay_s, jitter_s : every message is held delay_s +- U(jitter_s) (never below 0), s
    loss : probability that a message is dropped, in [0, 1)
    kill_link_at_s : from this time on, nothing passes (None: never); counted on the
        link's clock from its ``epoch`` (the simulated vehicle: its first entry into OFFBOARD)
    seed : of the link's random draws
    """

    delay_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    kill_link_at_s: float | None = None
    seed: int = 0


class DelayLine:
    """Messages in, the same messages out once their delay has passed (or dropped).

    Times are the link's own clock (s); ``push`` then ``due`` with a later time. The cut
    counts from ``epoch`` (link time, s; None: not yet, the link cannot be cut): a fault
    meant "T s into the flight" must not depend on how long the other side took to start.
    """

    def __init__(self, faults: LinkFaults, rng: np.random.Generator, epoch: float | None = 0.0):
        self.faults = faults
        self.rng = rng
        self.epoch = epoch
        self.queue: list = []  # (release time, sequence, message)
        self.seq = 0
        self.dropped = 0

    def dead(self, t: float) -> bool:
        k = self.faults.kill_link_at_s
        return k is not None and self.epoch is not None and t - self.epoch >= k

    def push(self, t: float, message) -> None:
        f = self.faults
        if self.dead(t) or (f.loss > 0 and self.rng.random() < f.loss):
            self.dropped += 1
            return
        jitter = self.rng.uniform(-f.jitter_s, f.jitter_s) if f.jitter_s else 0.0
        self.seq += 1
        heapq.heappush(self.queue, (t + max(0.0, f.delay_s + jitter), self.seq, message))

    def due(self, t: float):
        """The messages whose release time has come, in release order."""
        while self.queue and self.queue[0][0] <= t:
            yield heapq.heappop(self.queue)[2]
