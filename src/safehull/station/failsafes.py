"""What makes the station refuse a flight or give a vehicle up: decisions only, from what
the station knows (tracks, the clock, VEHICLES.toml); the station carries them out.

- A scenario whose leaders (hence every x_d, a convex combination of them) or whose start
  leave the arena is refused before anything is armed.
- An own vehicle whose state is older than ``stale_after_s`` (or whose link died) is lost:
  commanded to land (or, with ``lost_action = "hold"``, to loiter); so is one outside the
  arena by more than ``arena_margin_m``, and one that left OFFBOARD during the mission (its
  heartbeat says another mode: its own failsafe, or a pilot, took it).
- In per-vehicle mode, a peer not heard for ``stale_after_s``, or one that announces it
  is landing, is lost.

A lost vehicle then becomes an obstacle for the others
(:meth:`~safehull.station.controller.StationController.treat_as_obstacles`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from safehull.leaders import evaluate_leaders
from safehull.station import mavlink as ml


class StationError(RuntimeError):
    """The flight could not start or was aborted (the message says why)."""


def check_arena(scenario, arena) -> None:
    """Refuse (StationError) a scenario whose leaders or start leave ``arena``
    ([[x, y, z] low, [x, y, z] high], m), checked every 50 ms of the horizon."""
    if arena is None:
        return
    lo, hi = np.asarray(arena[0], float), np.asarray(arena[1], float)
    t = np.arange(0.0, scenario.horizon + 1e-9, 0.05)
    p, _, _ = evaluate_leaders(scenario.maneuver, t)
    outside = np.any((p < lo) | (p > hi), axis=-1)
    if outside.any():
        k, j = np.argwhere(outside)[0]
        raise StationError(
            f"arena: leader L{j + 1} leaves the arena at t = {t[k]:.2f} s "
            f"(at {np.round(p[k, j], 2).tolist()}); the flight is refused"
        )
    start = np.asarray(scenario.initial_position, float)
    bad = np.nonzero(np.any((start < lo) | (start > hi), axis=1))[0]
    if len(bad):
        raise StationError(f"arena: followers {(bad + 1).tolist()} start outside it")


class Verdict(NamedTuple):
    """A vehicle given up: why, and whether it is told to hold (else to land)."""

    reason: str
    hold: bool = False


def own_vehicle_verdict(track, now: float, vehicles, flying: bool = False) -> Verdict | None:
    """Whether an own vehicle is lost now: stale state, outside the arena, or (``flying``:
    during the mission) a heartbeat since its switch to OFFBOARD in another mode (its own
    failsafe took it: it no longer flies the station's setpoints)."""
    main, _ = ml.px4_mode_of(track.custom_mode)
    # a heartbeat sent before the switch may come after its ack on a jittery link: only
    # one heard half a second after the ack says what mode the vehicle is in
    fresh = track.heartbeat_at > track.offboard_at + 0.5
    if flying and fresh and main != ml.MAIN_MODE_OFFBOARD:
        return Verdict(f"left OFFBOARD (now {ml.px4_mode_name(track.custom_mode)})")
    age = now - track.position_at
    if age > vehicles.stale_after_s:
        return Verdict(f"state {age:.2f} s old", vehicles.lost_action == "hold")
    arena = vehicles.arena
    if arena is not None:
        margin = vehicles.arena_margin_m
        lo, hi = np.asarray(arena[0]) - margin, np.asarray(arena[1]) + margin
        if np.any(track.x < lo) or np.any(track.x > hi):
            return Verdict(f"outside the arena at {np.round(track.x, 2).tolist()}")
    return None


def peer_verdict(track, now: float, stale_after_s: float, landing: bool) -> Verdict | None:
    """Whether a peer's vehicle is lost now: not heard for too long, or landing."""
    age = now - track.position_at
    if age > stale_after_s:
        return Verdict(f"peer not heard for {age:.2f} s")
    if landing:
        return Verdict("peer landing")
    return None
