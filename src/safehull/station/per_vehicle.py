"""Per-vehicle mode (``safehull follower --id I``): one follower's process among the
others', and what they agree on over the peer link (:mod:`safehull.station.peers`).

Each process announces its follower's measured state, its FTO estimate and its phase at
20 Hz, and hears the others' (their last announced x_j, v_j and v_hat_jd stand for the
shared snapshot of the central station). After its own take-off it announces that it
holds at the start; when it has heard every follower do so, the mission starts at the
latest of those times plus ``start_lead_s`` (the same instant for all: each computes it
from the same announcements), on the shared wall clock.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from safehull.station import peers as pr
from safehull.station.failsafes import StationError

#: How often a process announces itself to the others, s.
ANNOUNCE_PERIOD_S = 0.05


class PeerSide:
    """Follower ``me`` (0-based) of a team of ``n`` and the other processes' followers.

    ``clock()`` is the shared wall clock (s), ``now()`` the station's time (s from its
    flight's start), ``event`` its event log."""

    def __init__(self, vehicles, me: int, n: int, key, faults, clock, now, event):
        missing = [v.follower for v in vehicles.vehicle if v.peer is None]
        if missing:
            raise StationError(f"vehicle.peer: followers {missing} have no peer address")
        addresses = [pr.parse_address(v.peer) for v in vehicles.vehicle]
        try:
            self.link = pr.PeerLink(me, addresses, key, faults, clock)
        except OSError as exc:
            raise StationError(f"peer address {vehicles.vehicle[me].peer}: {exc}") from None
        self.me, self.n = me, n
        self.clock, self.now, self.event = clock, now, event
        self.ready_at = np.nan  # wall clock when this follower held at its start
        self.phase = [pr.CONNECTING] * n  # as each other follower last announced it
        self.ready = np.full(n, np.nan)
        self.next_announce = 0.0

    @property
    def socket(self):
        return self.link.sock

    def hear(self, tracks, vhat: np.ndarray) -> None:
        """The others' announcements into their tracks and ``vhat`` (N, 3), each phase
        change an event."""
        now = self.now()
        for msg in self.link.receive():
            j = msg.follower
            if j == self.me:
                continue
            track = tracks[j]
            if np.all(np.isfinite(msg.x)) and np.all(np.isfinite(msg.v)):
                track.x, track.v = msg.x, msg.v
                track.position_at = track.heartbeat_at = now
            if np.all(np.isfinite(msg.vhat)):
                vhat[j] = msg.vhat
            if msg.phase != self.phase[j]:
                self.event(j + 1, f"announces {pr.PHASE_NAMES[msg.phase]}")
            self.phase[j] = msg.phase
            self.ready[j] = msg.ready_at_s

    def announce(self, phase: int, track, vhat_me: np.ndarray) -> None:
        """Tell the others this follower's state, estimate and phase."""
        self.link.send(phase, self.ready_at, track.x, track.v, vhat_me)
        self.next_announce = self.now() + ANNOUNCE_PERIOD_S

    def others_landing(self) -> bool:
        return any(self.phase[j] == pr.LANDING for j in range(self.n) if j != self.me)

    def agree_start(self, t0: float, vehicles, pump, hold, own_lost: Callable[[], bool],
                    aborted: Callable[[], bool]) -> tuple[float | None, str | None]:  # fmt: skip
        """Hold at the start, announced as ready, until every follower is (``pump``: the
        link, the hold and the failsafes); then wait for the agreed instant (``hold``: the
        link and the hold). Returns (start in station time, None), or (None, why not) when
        not all were ready in time (why None: aborted meanwhile)."""
        self.ready_at = self.clock()
        self.ready[self.me] = self.ready_at
        self.event(None, "at the start: waiting for every follower")
        end = self.now() + vehicles.ready_timeout_s
        ready = ()
        while self.now() < end and not aborted():
            pump()
            if own_lost():
                return None, "own vehicle lost before the start"
            if self.others_landing():
                return None, "a follower is landing before the start"
            ready = [j for j in range(self.n) if np.isfinite(self.ready[j])]
            if len(ready) == self.n:
                start = float(self.ready.max()) + vehicles.start_lead_s - t0
                while self.now() < start and not aborted():
                    hold()
                    time.sleep(0.002)
                return start, None
            time.sleep(0.01)
        if aborted():
            return None, None
        missing = sorted(set(range(1, self.n + 1)) - {j + 1 for j in ready})
        return None, f"followers {missing} not ready within {vehicles.ready_timeout_s} s"

    def close(self) -> None:
        self.link.close()
