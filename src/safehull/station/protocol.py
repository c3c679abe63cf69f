"""The offboard protocol as PX4 requires it, step by step: heartbeats and a state from
every vehicle, setpoints streamed before the switch to OFFBOARD (PX4 refuses it
otherwise), arm, OFFBOARD, take-off to the scenario's start, and at the end land every
vehicle and wait for the disarms. Every command's COMMAND_ACK is checked, with bounded
retries.

Each step takes the station's :class:`~safehull.station.link.VehicleLinks` and a
``pump()`` callback that keeps the link alive while it waits (read messages, heartbeats,
the position holds, and whatever checks the station runs meanwhile); a step that fails
returns why (the station aborts), one that succeeds returns None.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from safehull.station import mavlink as ml

Pump = Callable[[], None]


def command(links, i: int, command_id: int, params, vehicles, pump: Pump) -> bool:
    """COMMAND_LONG to own vehicle i with up to ``command_retries`` tries, each waiting
    ``ack_timeout_s`` for its COMMAND_ACK; a refusal is retried after a pause."""
    for attempt in range(vehicles.command_retries):
        sent = links.now()
        links.command_long(i, command_id, params, confirmation=attempt)
        while links.now() - sent < vehicles.ack_timeout_s:
            pump()
            ack = links.tracks[i].acks.get(command_id)
            if ack is not None and ack[1] >= sent:
                if ack[0] == ml.mav.MAV_RESULT_ACCEPTED:
                    return True
                break  # refused: try again after a pause
            time.sleep(0.01)
        time.sleep(0.05)
    links.event(i + 1, f"command {command_id} not accepted after {vehicles.command_retries} tries")
    return False


def wait_for_vehicles(links, own, vehicles, pump: Pump, aborted: Callable[[], bool]):
    """Until every own vehicle has sent a heartbeat and a state; why not, on time-out."""
    links.event(None, "waiting for every vehicle's heartbeat and state")
    start = links.now()
    tracks = [links.tracks[i] for i in own]
    while links.now() - start < vehicles.heartbeat_timeout_s and not aborted():
        pump()
        if all(np.isfinite(t.heartbeat_at) and np.isfinite(t.position_at) for t in tracks):
            links.event(None, "all vehicles heard")
            for i in own:
                links.configure_streams(i, vehicles.state_rate_hz, vehicles.quiet_streams)
            return None
        time.sleep(0.02)
    missing = [i + 1 for i in own if not np.isfinite(links.tracks[i].position_at)]
    return f"no heartbeat or state from followers {missing} within {vehicles.heartbeat_timeout_s} s"


def arm_and_offboard(links, own, vehicles, pump: Pump):
    """Hold where each vehicle is, stream that for ``prestream_s``, then arm each and
    switch each to OFFBOARD."""
    links.holds = [t.x.copy() for t in links.tracks]
    end = links.now() + vehicles.prestream_s
    while links.now() < end:  # PX4 switches to OFFBOARD only while setpoints stream
        pump()
        time.sleep(1.0 / vehicles.rate_hz)
    m = ml.mav
    for i in own:
        if not command(links, i, m.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), vehicles, pump):
            return f"follower {i + 1} did not arm"
        links.event(i + 1, "armed")
    offboard = (m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ml.MAIN_MODE_OFFBOARD)
    for i in own:
        if not command(links, i, m.MAV_CMD_DO_SET_MODE, offboard, vehicles, pump):
            return f"follower {i + 1} refused OFFBOARD"
        links.tracks[i].offboard_at = links.now()
        links.event(i + 1, "offboard")
    return None


def take_off(links, own, start: np.ndarray, vehicles, pump: Pump, aborted: Callable[[], bool]):
    """Position holds at the scenario's start (N, 3) until every own vehicle is within
    0.15 m of it and slower than 0.2 m/s; nothing when the mission starts on the floor."""
    if np.all(start[own, 2] <= 0.05):
        return None  # the mission starts on the floor (its leaders take off)
    links.holds = [s.copy() for s in start]
    links.event(None, "taking off to the scenario's start")
    t_end = links.now() + vehicles.takeoff_timeout_s
    tracks = [links.tracks[i] for i in own]
    while links.now() < t_end and not aborted():
        pump()
        error = max(np.linalg.norm(t.x - start[i]) for i, t in zip(own, tracks, strict=True))
        if error < 0.15 and max(np.linalg.norm(t.v) for t in tracks) < 0.2:
            links.event(None, "at the start")
            return None
        time.sleep(1.0 / vehicles.rate_hz)
    return None if aborted() else "take-off did not reach the start in time"


def land_all(links, own, vehicles, listen: Pump) -> None:
    """LAND to every own vehicle heard, then wait (``listen``: read and heartbeat, no
    setpoints) until every vehicle heard in the last 3 s is disarmed; one whose
    EXTENDED_SYS_STATE says it is on the ground is disarmed at once."""
    for i in own:
        if links.tracks[i].armed or np.isfinite(links.tracks[i].heartbeat_at):
            links.land(i)
    links.event(None, "landing every vehicle")
    end = links.now() + vehicles.land_timeout_s
    touched = set()
    while links.now() < end:
        listen()
        for i in own:  # on the ground by its own land detector: disarm it now, as a GCS
            track = links.tracks[i]  # would (PX4 would by itself after COM_DISARM_LAND)
            on_ground = track.landed_state == ml.mav.MAV_LANDED_STATE_ON_GROUND
            if on_ground and track.armed and i not in touched:
                touched.add(i)
                links.event(i + 1, "landed")
                links.command_long(i, ml.mav.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,))
        alive = [links.tracks[i] for i in own]
        alive = [t for t in alive if links.now() - t.heartbeat_at < 3.0]
        if not any(t.armed for t in alive):
            links.event(None, "all heard vehicles disarmed")
            return
        time.sleep(0.05)
    links.event(None, "land timeout: vehicles still armed")
