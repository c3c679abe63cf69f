"""How old a stamped message is on its sender's clock: the offset to each sender's clock from
the TIMESYNC answers to one's own requests, as PX4 estimates it.

A request carries one's clock (``ts1``, ns); the answer carries the sender's (``tc1``) and
the request's ``ts1`` echoed. With the round trip ``now - ts1`` split evenly both ways the
sender's clock is ``tc1 - (ts1 + now) / 2`` ahead; of the ten newest answers the one with the
shortest round trip gives the offset (the least queueing in it). A stamp on the sender's
clock (``time_boot_ms``) then has an age.
"""

from __future__ import annotations

import time

#: Stamps further off than this are on another clock (not comparable), ms.
OTHER_CLOCK_MS = 10_000.0


class SenderClocks:
    """The offsets of the senders' clocks (ns), from TIMESYNC answers, by sender id."""

    def __init__(self, keep: int = 10):
        self.keep = keep
        self.samples: dict[int, list[tuple[int, int]]] = {}  # sender -> (round trip, offset)

    def answer(self, sender: int, their_ns: int, our_sent_ns: int, now_ns: int | None = None):
        """One TIMESYNC answer from ``sender`` to our request sent at ``our_sent_ns``."""
        now = time.monotonic_ns() if now_ns is None else now_ns
        rtt = now - our_sent_ns
        if 0 < rtt < 1_000_000_000:
            samples = self.samples.setdefault(sender, [])
            samples.append((rtt, their_ns - (our_sent_ns + now) // 2))
            del samples[: -self.keep]

    def age_ms(self, sender: int, stamp_ms: float, now_ns: int | None = None) -> float | None:
        """The age (ms) of a stamp on ``sender``'s clock; None if that clock is not synced
        yet or the stamp is on another clock."""
        samples = self.samples.get(sender)
        if not samples:
            return None
        now = time.monotonic_ns() if now_ns is None else now_ns
        age = (now + min(samples)[1]) / 1e6 - stamp_ms
        return None if abs(age) > OTHER_CLOCK_MS else age
