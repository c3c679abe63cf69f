"""The MAVLink side of the vehicles one station process flies: their links and ids, what
is known of each (:class:`VehicleTrack`, from HEARTBEAT, LOCAL_POSITION_NED,
ATTITUDE_QUATERNION or ODOMETRY, EXTENDED_SYS_STATE, COMMAND_ACK, STATUSTEXT), the GCS
heartbeat and the link round trip (TIMESYNC), and every message the station sends a
vehicle, encoded once here: position holds, acceleration or attitude setpoints,
COMMAND_LONG, stream rates, land and loiter. A vehicle's TIMESYNC and PING requests are
answered, as a ground station answers PX4's; every other message PX4 streams (ATTITUDE,
SYS_STATUS, BATTERY_STATUS, HIGHRES_IMU, ...) is read and dropped.

Frames: the station is ENU; NED/FRD exist only inside the encoders of
:mod:`safehull.station.mavlink`. A state that jumps by more than ``jump_limit_m`` from the
last is refused (counted, an event); a non-finite one is ignored.
"""

from __future__ import annotations

import select
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from safehull.station import mavlink as ml

#: The streams of PX4's onboard link the station never reads, the costliest first.
UNREAD_STREAMS = ("ATTITUDE", "HIGHRES_IMU", "ALTITUDE", "VFR_HUD", "ATTITUDE_TARGET",
                  "POSITION_TARGET_LOCAL_NED")  # fmt: skip


@dataclass
class VehicleTrack:
    """What the station knows of one vehicle (ENU, station time in s)."""

    x: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    v: np.ndarray = field(default_factory=lambda: np.zeros(3))
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    position_at: float = -np.inf  # station time of the last position message, s
    attitude_at: float = -np.inf
    heartbeat_at: float = -np.inf
    offboard_at: float = np.inf  # when its switch to OFFBOARD was acknowledged
    armed: bool = False
    custom_mode: int = 0
    acks: dict = field(default_factory=dict)  # command -> (result, station time)
    lost: bool = False
    jumps: int = 0
    odometry_refused: int = 0
    #: MAV_LANDED_STATE from EXTENDED_SYS_STATE (None: the vehicle sends none)
    landed_state: int | None = None
    #: the state messages heard from it (LOCAL_POSITION_NED, ATTITUDE_QUATERNION, ODOMETRY)
    state_sources: set = field(default_factory=set)


class VehicleLinks:
    """The links of the followers in ``own`` (0-based) of a team of ``n``, and a track
    for every follower (the others' are filled from the peer link in per-vehicle mode).

    ``now()`` is the station's clock (s), ``event(follower or None, text)`` its event log,
    ``log`` the FlightLog the TIMESYNC round trips (ns) and the setpoint ages the vehicles
    report go to while ``measuring``.
    """

    def __init__(self, vehicles, own, n: int, now: Callable[[], float], event, log):
        key = bytes.fromhex(vehicles.signing_key_hex) if vehicles.signing_key_hex else None
        self.signing_key = key
        self.links = {
            i: ml.open_link(vehicles.vehicle[i].endpoint, vehicles.gcs_system_id, 190, key)
            for i in own
        }
        self.tracks = [VehicleTrack() for _ in range(n)]
        self.system_ids = [v.system_id for v in vehicles.vehicle]
        self.jump_limit = float(vehicles.jump_limit_m)
        self.now, self.event = now, event
        self.log = log  # a FlightLog: the round trips and the vehicles' setpoint ages
        self.measuring = False
        self.holds: list | None = None  # ENU targets of the position holds, when holding
        self._next_heartbeat = 0.0
        self._next_timesync = 0.0
        self._timesync_sent: dict[int, int] = {}  # ts1 -> its monotonic_ns send time

    # --- what the vehicles say ------------------------------------------------------------
    def poll(self) -> None:
        """Read every waiting message of every own vehicle."""
        for i, link in self.links.items():
            track = self.tracks[i]
            while True:
                try:
                    msg = link.recv_match(blocking=False)
                except (OSError, ConnectionError):
                    break
                if msg is None:
                    break
                if msg.get_srcSystem() != self.system_ids[i]:
                    continue
                self._take(i, track, msg)

    def _accept_state(self, i, track, now, x, v, R=None) -> None:
        """A measured state (ENU; R with it for ODOMETRY) unless it jumps by more than
        jump_limit_m from the last (refused, counted) or is not finite (ignored)."""
        if np.all(np.isfinite(track.x)) and np.linalg.norm(x - track.x) > self.jump_limit:
            track.jumps += 1
            self.event(i + 1, f"position jump of {np.linalg.norm(x - track.x):.2f} m refused")
            return
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(v))):
            return
        if R is not None:
            if not np.all(np.isfinite(R)):
                return
            track.R, track.attitude_at = R, now
        track.x, track.v, track.position_at = x, v, now

    def _take(self, i: int, track: VehicleTrack, msg) -> None:
        kind = msg.get_type()
        now = self.now()
        if kind == "HEARTBEAT":
            track.heartbeat_at = now
            track.armed = bool(msg.base_mode & ml.mav.MAV_MODE_FLAG_SAFETY_ARMED)
            if track.lost and msg.custom_mode != track.custom_mode:
                self.event(i + 1, f"mode now {ml.px4_mode_name(msg.custom_mode)}")
            track.custom_mode = msg.custom_mode
        elif kind == "LOCAL_POSITION_NED":
            track.state_sources.add(kind)
            x = ml.ned_to_enu([msg.x, msg.y, msg.z])
            v = ml.ned_to_enu([msg.vx, msg.vy, msg.vz])
            self._accept_state(i, track, now, x, v)
        elif kind == "ATTITUDE_QUATERNION":
            track.state_sources.add(kind)
            track.R = ml.attitude_from_setpoint([msg.q1, msg.q2, msg.q3, msg.q4])
            track.attitude_at = now
        elif kind == "ODOMETRY":
            state = ml.state_from_odometry(msg)
            if state is None:
                if not track.odometry_refused:
                    self.event(
                        i + 1,
                        f"ODOMETRY in frames {msg.frame_id}/{msg.child_frame_id}"
                        " refused (expected a pose in LOCAL_NED or LOCAL_FRD)",
                    )
                track.odometry_refused += 1
                return
            track.state_sources.add(kind)
            self._accept_state(i, track, now, *state)
        elif kind == "EXTENDED_SYS_STATE":
            track.landed_state = msg.landed_state
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:  # the vehicle's own request (PX4 sends them): answer it with
                # the clock the setpoints are stamped with, so the vehicle can age them
                self.links[i].mav.timesync_send(int(now * 1e9), msg.ts1)
                return
            sent = self._timesync_sent.pop(msg.ts1, None)
            if sent is not None and self.measuring:
                self.log.round_trip.append(time.monotonic_ns() - sent)
        elif kind == "NAMED_VALUE_FLOAT":
            name = msg.name.rstrip("\x00") if isinstance(msg.name, str) else ""
            if name == "SP_AGE" and self.measuring and np.isfinite(msg.value):
                self.log.setpoint_age.append(float(msg.value) * 1e-3)
            elif name == "SP_STALE":
                self.log.setpoints_stale[i + 1] = int(msg.value)
        elif kind == "PING":
            if msg.target_system == 0 and msg.target_component == 0:  # a request: answer
                self.links[i].mav.ping_send(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                            msg.get_srcComponent())  # fmt: skip
        elif kind == "COMMAND_ACK":
            track.acks[msg.command] = (msg.result, now)
        elif kind == "STATUSTEXT":
            self.event(i + 1, "vehicle: " + msg.text.rstrip("\x00"))

    def wait_until(self, deadline: float, on_ready: Callable[[], None], extra_sockets=()):
        """Sleep until ``deadline`` (station time), calling ``on_ready`` as each message
        arrives (so a state's arrival time, the state age at the tick and round trips are
        measured to the arrival, not to the next tick)."""
        # pymavlink's UDP and TCP links keep their socket as ``port``
        ports = (getattr(link, "port", None) for link in self.links.values())
        sockets = [port for port in ports if hasattr(port, "fileno")] + list(extra_sockets)
        while True:
            left = deadline - self.now()
            if left <= 0:
                return
            if not sockets or left < 5e-4:  # no read may push the tick past its slot
                time.sleep(left)
                return
            try:
                ready, _, _ = select.select(sockets, [], [], left)
            except (OSError, ValueError):  # a closed socket: sleep out the tick
                time.sleep(max(0.0, deadline - self.now()))
                return
            if ready:
                on_ready()

    # --- what the station sends -----------------------------------------------------------
    def heartbeats(self) -> None:
        """GCS heartbeats at 1 Hz; TIMESYNC requests (the link round trip) at 5 Hz."""
        if self.now() >= self._next_heartbeat:
            m = ml.mav
            for link in self.links.values():
                link.mav.heartbeat_send(
                    m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE
                )
            self._next_heartbeat = self.now() + 1.0
        if self.now() >= self._next_timesync:
            if len(self._timesync_sent) > 100:  # unanswered: a vehicle that does not reply
                self._timesync_sent.clear()
            for link in self.links.values():
                sent = time.monotonic_ns()
                ts1 = (sent // 1000) * 1000 + len(self._timesync_sent) % 1000  # unique
                self._timesync_sent[ts1] = sent
                link.mav.timesync_send(0, ts1)
            self._next_timesync = self.now() + 0.2

    def restart_clocks(self) -> None:
        """The next heartbeat at once (a flight's clock starts again from 0)."""
        self._next_heartbeat = 0.0

    def command_long(self, i: int, command: int, params, confirmation: int = 0) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.links[i].mav.command_long_send(self.system_ids[i], 1, command, confirmation, *p)

    def configure_streams(self, i: int, rate_hz: float, quiet: bool) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL to vehicle i: its state messages (those heard from
        it) at ``rate_hz`` (PX4 streams LOCAL_POSITION_NED at 30 Hz on its onboard link
        unless asked) and, if ``quiet``, the high-rate streams the station does not read
        (:data:`UNREAD_STREAMS`, and ODOMETRY beside LOCAL_POSITION_NED) off. Best effort:
        a vehicle that refuses keeps its own rates, which the station reads and drops."""
        sources = self.tracks[i].state_sources
        if "LOCAL_POSITION_NED" in sources:
            sources = sources - {"ODOMETRY"}
        settings = [(name, 1e6 / rate_hz) for name in sorted(sources)]
        if quiet:
            unread = UNREAD_STREAMS + (("ODOMETRY",) if "ODOMETRY" not in sources else ())
            settings += [(name, -1.0) for name in unread]
        for name, interval_us in settings:
            msg_id = getattr(ml.mav, f"MAVLINK_MSG_ID_{name}")
            self.command_long(i, ml.mav.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us))

    def land(self, i: int) -> None:
        self.command_long(i, ml.mav.MAV_CMD_NAV_LAND, ())

    def loiter(self, i: int) -> None:
        """PX4's AUTO.LOITER: hold where it is."""
        m = ml.mav
        mode = (m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ml.MAIN_MODE_AUTO, ml.SUB_MODE_AUTO_LOITER)
        self.command_long(i, m.MAV_CMD_DO_SET_MODE, mode)

    def send_holds(self, yaw_enu: float) -> None:
        """Position setpoints (NED) at :attr:`holds` (ENU), if holding; none to a lost
        vehicle or for a target not known."""
        if self.holds is None:
            return
        m = ml.mav
        ms = int(self.now() * 1000) & 0xFFFFFFFF
        for i, link in self.links.items():
            target = self.holds[i]
            if self.tracks[i].lost or not np.all(np.isfinite(target)):
                continue
            n, e, d = ml.enu_to_ned(target)
            link.mav.set_position_target_local_ned_send(
                ms, self.system_ids[i], 1, m.MAV_FRAME_LOCAL_NED, ml.POSITION_ONLY,
                float(n), float(e), float(d), 0, 0, 0, 0, 0, 0, ml.yaw_ned(yaw_enu), 0,
            )  # fmt: skip

    def send_acceleration(self, i: int, a_enu: np.ndarray) -> None:
        """An acceleration setpoint (NED), the commanded a_i = u_i + g."""
        m = ml.mav
        ms = int(self.now() * 1000) & 0xFFFFFFFF
        a = ml.enu_to_ned(a_enu)
        self.links[i].mav.set_position_target_local_ned_send(
            ms, self.system_ids[i], 1, m.MAV_FRAME_LOCAL_NED, ml.ACCELERATION_ONLY,
            0, 0, 0, 0, 0, 0, float(a[0]), float(a[1]), float(a[2]), 0, 0,
        )  # fmt: skip

    def send_attitude(self, i: int, q_wxyz, throttle: float) -> None:
        """SET_ATTITUDE_TARGET: the attitude (FRD to NED, w x y z) and normalized thrust."""
        ms = int(self.now() * 1000) & 0xFFFFFFFF
        self.links[i].mav.set_attitude_target_send(
            ms, self.system_ids[i], 1, ml.ATTITUDE_IGNORE_RATES, [float(c) for c in q_wxyz],
            0.0, 0.0, 0.0, float(throttle),
        )  # fmt: skip

    def close(self) -> None:
        for link in self.links.values():
            link.close()
