"""The ground station: ``safehull fly SCENARIO --vehicles VEHICLES.toml``.

Every tick (``rate_hz``) it takes the latest state of every vehicle, runs the simulator's
compiled team tick (:func:`safehull.control.team.team_tick`: ESO, FTO, nominal, ECBF-QP)
with the measured dt, maps each command through (3)-(4) and sends each vehicle its
setpoint. Around the mission, the offboard protocol as PX4 requires it: heartbeats both
ways, setpoints streamed before the switch to OFFBOARD and always after, arm, take-off to
the scenario's start, the mission, land, disarm; every command's COMMAND_ACK checked with
bounded retries.

Failsafes, each logged with its time: a vehicle whose state is older than
``stale_after_s`` (or whose link died) is commanded to land, and from then on the others'
filter treats it as a static obstacle, a vertical cylinder through its last position (it
lands straight down) of radius D_s / 2 + ``lost_margin_m`` (the barrier seam), and it
leaves their sensing lists; a position that jumps by more than ``jump_limit_m`` in a tick
is refused (the last one is kept); Ctrl-C or SIGTERM lands everything. Its graph
neighbours keep hearing its last message (the containment of the others degrades
gracefully; a re-planned graph is future work).

Per-vehicle mode (``own=[i]``, run by ``safehull follower --id I``): the station flies
only follower i's vehicle and computes only its law
(:func:`~safehull.control.team.follower_tick`), on what it hears from the other followers'
processes over UDP (:mod:`safehull.station.peers`) instead of a shared snapshot: their
last announced x_j, v_j and v_hat_jd. After its own take-off it announces that it holds at
the start; when it has heard every follower do so, the mission starts at the latest of
those times plus ``start_lead_s`` (the same instant for all: each computes it from the
same announcements), on the shared wall clock. A peer not heard for ``stale_after_s``, or
that announces it is landing, becomes an obstacle as a lost vehicle does.

The flight's record (metrics, Result) is in :mod:`safehull.station.record`.
"""

from __future__ import annotations

import select
import signal
import time
from dataclasses import dataclass, field

import numpy as np

from safehull.control.barriers import static_barrier_table
from safehull.control.follower import make_scratch
from safehull.control.messages import make_heard
from safehull.control.team import follower_tick, make_report, team_tick
from safehull.leaders import evaluate_leaders, leader_table, leaders_at
from safehull.station import mavlink as ml
from safehull.station import peers as pr
from safehull.station.record import NOT_FLOWN, FlightLog, flight_result, flight_summary


class StationError(RuntimeError):
    """The flight could not start or was aborted (the message says why)."""


@dataclass
class VehicleTrack:
    """What the station knows of one vehicle."""

    x: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    v: np.ndarray = field(default_factory=lambda: np.zeros(3))
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    position_at: float = -np.inf  # station time of the last position message, s
    attitude_at: float = -np.inf
    heartbeat_at: float = -np.inf
    armed: bool = False
    custom_mode: int = 0
    acks: dict = field(default_factory=dict)  # command -> (result, station time)
    lost: bool = False
    jumps: int = 0
    odometry_refused: int = 0


class GroundStation:
    """The station for one scenario and its vehicles (see the module docstring)."""

    def __init__(self, scenario, vehicles, clock=None, on_event=None, own=None, peer_faults=None):
        """``own``: the 0-based followers this process flies (None: all, the central
        station; a list: per-vehicle mode, hearing the others over the peer link, with
        ``peer_faults`` emulated on what it sends)."""
        ml.require_pymavlink()
        self.scenario = scenario
        self.cfg = vehicles
        self.n = scenario.n_followers
        self.per_vehicle = own is not None
        self.own = sorted(own) if own is not None else list(range(self.n))
        # per-vehicle processes share the wall clock (the agreed start, message ages)
        self.clock = clock or (time.time if self.per_vehicle else time.monotonic)
        self.t0 = self.clock()
        self.tracks = [VehicleTrack() for _ in range(self.n)]
        self.log = FlightLog()
        self.on_event = on_event  # called with (t, follower or None, text) as it happens
        key = bytes.fromhex(vehicles.signing_key_hex) if vehicles.signing_key_hex else None
        self.links = {
            i: ml.open_link(vehicles.vehicle[i].endpoint, vehicles.gcs_system_id, 190, key)
            for i in self.own
        }
        self.peers = None
        if self.per_vehicle:
            missing = [v.follower for v in vehicles.vehicle if v.peer is None]
            if missing:
                raise StationError(f"vehicle.peer: followers {missing} have no peer address")
            addresses = [pr.parse_address(v.peer) for v in vehicles.vehicle]
            try:
                self.peers = pr.PeerLink(self.own[0], addresses, key, peer_faults, self.clock)
            except OSError as exc:
                where = vehicles.vehicle[self.own[0]].peer
                raise StationError(f"peer address {where}: {exc}") from None
        self.phase = pr.CONNECTING
        self.ready_at = np.nan  # wall clock when this follower held at its start
        self.peer_phase = [pr.CONNECTING] * self.n
        self.peer_ready = np.full(self.n, np.nan)
        self._next_announce = 0.0
        self._next_timesync = 0.0
        self._measuring = False
        self._timesync_sent: dict[int, int] = {}  # ts1 -> its monotonic_ns send time
        self.system_ids = [v.system_id for v in vehicles.vehicle]
        self.hover_thrust = [v.hover_thrust for v in vehicles.vehicle]
        vp = scenario.vehicle
        g = scenario.gravity
        self.mass = vp.mass if vp is not None else float(scenario.config.team.mass_kg)
        self.hover_force = self.mass * g
        self.tilt = [
            np.radians(v.max_tilt_deg)
            if v.max_tilt_deg
            else (vp.tilt_max if vp is not None else np.radians(35.0))
            for v in vehicles.vehicle
        ]
        self.thrust_range = (
            (vp.thrust_min, vp.thrust_max) if vp is not None else (0.0, 2.0 * self.hover_force)
        )
        self.gravity = np.array([0.0, 0.0, -g])
        self.abort_reason: str | None = None
        self.signal: int | None = None
        self._next_heartbeat = 0.0
        self._check_arena()
        self._setup_controller()

    def _check_arena(self) -> None:
        """Refuse a scenario whose leaders (hence every x_d, a convex combination of them)
        or whose start leave the arena."""
        arena = self.cfg.arena
        if arena is None:
            return
        lo, hi = np.asarray(arena[0], float), np.asarray(arena[1], float)
        sc = self.scenario
        t = np.arange(0.0, sc.config.time.horizon_s + 1e-9, 0.05)
        p, _, _ = evaluate_leaders(sc.maneuver, t)
        outside = np.any((p < lo) | (p > hi), axis=-1)
        if outside.any():
            k, j = np.argwhere(outside)[0]
            raise StationError(
                f"arena: leader L{j + 1} leaves the arena at t = {t[k]:.2f} s "
                f"(at {np.round(p[k, j], 2).tolist()}); the flight is refused"
            )
        start = np.asarray(sc.initial_position, float)
        bad = np.nonzero(np.any((start < lo) | (start > hi), axis=1))[0]
        if len(bad):
            raise StationError(f"arena: followers {(bad + 1).tolist()} start outside it")

    # --- the controller -----------------------------------------------------------------
    def _setup_controller(self) -> None:
        sc = self.scenario
        omega_dt = float(sc.eso_bandwidth.max()) / self.cfg.rate_hz
        if omega_dt > 0.2:
            raise StationError(
                f"rate_hz = {self.cfg.rate_hz}: the ESO's bandwidth needs omega * dt <= 0.2 "
                f"(got {omega_dt:.3g}); raise rate_hz"
            )
        self.design = sc.controller
        self.base_barriers = self.design.barriers
        n, m = self.n, sc.graph.n_leaders
        self.leaders = leader_table(sc.maneuver)
        self.leader_prq = [np.zeros((m, 3)) for _ in range(3)]
        self.eso = np.zeros((n, 3, 3))
        self.vhat = sc.fto_initial.copy()
        self.peer_vhat = sc.fto_initial.copy()  # the others' last announced v_hat_jd
        self.u = np.zeros((n, 3))
        self.u_nominal = np.zeros((n, 3))
        self.report = make_report(n)
        self.heard = make_heard(n, m, n)
        self.scratch = make_scratch(n - 1 + len(self.base_barriers) + n)
        self._sensing()
        self.R_d = np.eye(3)
        self.q = np.zeros((n, 4))
        self.throttle = np.zeros(n)
        self.tilt_array = np.asarray(self.tilt, float)
        self.hover_array = np.asarray(self.hover_thrust, float)

    def _sensing(self) -> None:
        """Sensing candidates: every vehicle that is not lost."""
        alive = [j for j in range(self.n) if not self.tracks[j].lost]
        ptr, index = [0], []
        for i in range(self.n):
            index += [j for j in alive if j != i]
            ptr.append(len(index))
        self.sensed_ptr = np.array(ptr, dtype=np.int64)
        self.sensed_index = np.array(index, dtype=np.int64)

    def warm_up(self) -> None:
        """Compile everything a tick calls before any vehicle is armed (numba caches it on
        disk): a compilation inside the mission would stall the ticks for seconds."""
        x = np.asarray(self.scenario.initial_position, float)
        self._tick(0.0, 1.0 / self.cfg.rate_hz, x.copy(), np.zeros_like(x), dry=True)
        self._attitude_setpoints(np.tile(np.eye(3), (self.n, 1, 1)))

    def _tick(self, t: float, dt: float, x: np.ndarray, v: np.ndarray, dry: bool = False):
        p, q, r = self.leader_prq
        leaders_at(self.leaders, t, p, q, r)
        eso, vhat = (self.eso.copy(), self.vhat.copy()) if dry else (self.eso, self.vhat)
        if self.per_vehicle:
            bus_vhat = self.peer_vhat.copy()
            for i in self.own:
                bus_vhat[i] = vhat[i]
            for i in self.own:
                status, modified, slack, rows, fallback = follower_tick(
                    i, t, dt, self.design, x, v, bus_vhat, p, q, self.sensed_ptr,
                    self.sensed_index, eso[i], vhat[i], self.heard, self.scratch, self.u[i],
                    self.u_nominal[i],
                )  # fmt: skip
                report = self.report
                report.status[i], report.modified[i], report.slack[i] = status, modified, slack
                report.rows[i], report.fallback[i] = rows, fallback
                report.finite[i] = bool(np.all(np.isfinite(self.u[i])))
            return
        team_tick(
            t,
            dt,
            self.design,
            x,
            v,
            vhat.copy(),
            p,
            q,
            self.sensed_ptr,
            self.sensed_index,
            eso,
            vhat,
            self.heard,
            self.scratch,
            self.u,
            self.u_nominal,
            self.report,
        )

    # --- the link -----------------------------------------------------------------------
    def now(self) -> float:
        return self.clock() - self.t0

    def event(self, follower: int | None, text: str) -> None:
        entry = (round(self.now(), 3), follower, text)
        self.log.events.append(entry)
        if self.on_event is not None:
            self.on_event(*entry)

    def poll(self) -> None:
        """Read every waiting message of every vehicle (and of every peer)."""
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
                self._update(i, track, msg)
        if self.peers is not None:
            self._hear_peers()

    def _accept_state(self, i, track, now, x, v, R=None) -> None:
        """A measured state (ENU; R with it for ODOMETRY) unless it jumps by more than
        jump_limit_m from the last (refused, counted) or is not finite (ignored)."""
        if np.all(np.isfinite(track.x)) and np.linalg.norm(x - track.x) > self.cfg.jump_limit_m:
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

    def _hear_peers(self) -> None:
        now = self.now()
        for msg in self.peers.receive():
            j = msg.follower
            if j in self.links:
                continue
            track = self.tracks[j]
            if np.all(np.isfinite(msg.x)) and np.all(np.isfinite(msg.v)):
                track.x, track.v = msg.x, msg.v
                track.position_at = track.heartbeat_at = now
            if np.all(np.isfinite(msg.vhat)):
                self.peer_vhat[j] = msg.vhat
            if msg.phase != self.peer_phase[j]:
                self.event(j + 1, f"announces {pr.PHASE_NAMES[msg.phase]}")
            self.peer_phase[j] = msg.phase
            self.peer_ready[j] = msg.ready_at_s

    def announce(self) -> None:
        """Tell the other followers this one's state, estimate and phase."""
        if self.peers is None:
            return
        i = self.own[0]
        track = self.tracks[i]
        self.peers.send(self.phase, self.ready_at, track.x, track.v, self.vhat[i])
        self._next_announce = self.now() + 0.05

    def _update(self, i: int, track: VehicleTrack, msg) -> None:
        kind = msg.get_type()
        now = self.now()
        if kind == "HEARTBEAT":
            track.heartbeat_at = now
            track.armed = bool(msg.base_mode & ml.mav.MAV_MODE_FLAG_SAFETY_ARMED)
            if track.lost and msg.custom_mode != track.custom_mode:
                self.event(i + 1, f"mode now {ml.px4_mode_name(msg.custom_mode)}")
            track.custom_mode = msg.custom_mode
        elif kind == "LOCAL_POSITION_NED":
            x = ml.ned_to_enu([msg.x, msg.y, msg.z])
            v = ml.ned_to_enu([msg.vx, msg.vy, msg.vz])
            self._accept_state(i, track, now, x, v)
        elif kind == "ATTITUDE_QUATERNION":
            track.R = ml.attitude_from_setpoint([msg.q1, msg.q2, msg.q3, msg.q4])
            track.attitude_at = now
        elif kind == "ODOMETRY":
            state = ml.state_from_odometry(msg)
            if state is None:
                if not track.odometry_refused:
                    self.event(
                        i + 1,
                        f"ODOMETRY in frames {msg.frame_id}/{msg.child_frame_id}"
                        " refused (expected LOCAL_NED, LOCAL_NED or BODY_FRD)",
                    )
                track.odometry_refused += 1
                return
            self._accept_state(i, track, now, *state)
        elif kind == "TIMESYNC":
            sent = self._timesync_sent.pop(msg.ts1, None)
            if msg.tc1 != 0 and sent is not None and self._measuring:
                self.log.round_trip.append(time.monotonic_ns() - sent)
        elif kind == "COMMAND_ACK":
            track.acks[msg.command] = (msg.result, now)
        elif kind == "STATUSTEXT":
            self.event(i + 1, "vehicle: " + msg.text.rstrip("\x00"))

    def heartbeats(self) -> None:
        """GCS heartbeats at 1 Hz; between mission ticks, announcements to peers at 20 Hz."""
        if self.now() >= self._next_heartbeat:
            m = ml.mav
            for link in self.links.values():
                link.mav.heartbeat_send(
                    m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE
                )
            self._next_heartbeat = self.now() + 1.0
        if self.peers is not None and self.now() >= self._next_announce:
            self.announce()
        if self.now() >= self._next_timesync:  # link round trip, 5 Hz
            if len(self._timesync_sent) > 100:  # unanswered: a vehicle that does not reply
                self._timesync_sent.clear()
            for link in self.links.values():
                sent = time.monotonic_ns()
                ts1 = (sent // 1000) * 1000 + len(self._timesync_sent) % 1000  # unique
                self._timesync_sent[ts1] = sent
                link.mav.timesync_send(0, ts1)
            self._next_timesync = self.now() + 0.2

    def command(self, i: int, command: int, *params: float) -> bool:
        """COMMAND_LONG with up to ``command_retries`` tries, each waiting for its ack."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(self.cfg.command_retries):
            sent = self.now()
            self.links[i].mav.command_long_send(self.system_ids[i], 1, command, attempt, *p)
            while self.now() - sent < self.cfg.ack_timeout_s:
                self.poll()
                self.heartbeats()
                self.hold_setpoints()
                ack = self.tracks[i].acks.get(command)
                if ack is not None and ack[1] >= sent:
                    if ack[0] == ml.mav.MAV_RESULT_ACCEPTED:
                        return True
                    break  # refused: try again after a pause
                time.sleep(0.01)
            time.sleep(0.05)
        self.event(i + 1, f"command {command} not accepted after {self.cfg.command_retries} tries")
        return False

    # --- setpoints ----------------------------------------------------------------------
    def _hold_targets(self):
        return [t.x.copy() for t in self.tracks]

    def hold_setpoints(self, targets=None) -> None:
        """Position setpoints (NED) at the given ENU targets, or where each vehicle is."""
        targets = targets if targets is not None else getattr(self, "_holds", None)
        if targets is None:
            return
        m = ml.mav
        ms = int(self.now() * 1000) & 0xFFFFFFFF
        for i, link in self.links.items():
            if self.tracks[i].lost or not np.all(np.isfinite(targets[i])):
                continue
            n, e, d = ml.enu_to_ned(targets[i])
            link.mav.set_position_target_local_ned_send(
                ms,
                self.system_ids[i],
                1,
                m.MAV_FRAME_LOCAL_NED,
                ml.POSITION_ONLY,
                float(n),
                float(e),
                float(d),
                0,
                0,
                0,
                0,
                0,
                0,
                ml.yaw_ned(self.scenario.yaw),
                0,
            )

    def send_command(self, i: int) -> None:
        """Follower i's command u_i as its setpoint."""
        link, m = self.links[i], ml.mav
        ms = int(self.now() * 1000) & 0xFFFFFFFF
        u = self.u[i]
        if self.cfg.setpoint == "acceleration":
            a = ml.enu_to_ned(u + self.gravity)
            link.mav.set_position_target_local_ned_send(
                ms,
                self.system_ids[i],
                1,
                m.MAV_FRAME_LOCAL_NED,
                ml.ACCELERATION_ONLY,
                0,
                0,
                0,
                0,
                0,
                0,
                float(a[0]),
                float(a[1]),
                float(a[2]),
                0,
                0,
            )
            return
        link.mav.set_attitude_target_send(
            ms,
            self.system_ids[i],
            1,
            ml.ATTITUDE_IGNORE_RATES,
            self.q[i].tolist(),
            0.0,
            0.0,
            0.0,
            float(self.throttle[i]),
        )

    def _attitude_setpoints(self, R: np.ndarray) -> None:
        """q and throttle of every vehicle for its command and measured attitude R."""
        ml.attitude_setpoints(
            self.u, R, self.mass, self.scenario.yaw, self.tilt_array, *self.thrust_range,
            self.hover_force, self.hover_array, self.R_d, self.q, self.throttle,
        )  # fmt: skip

    def send_commands(self) -> None:
        """Every flying follower's command as its setpoint (attitude setpoints computed for
        all in one compiled call)."""
        if self.cfg.setpoint == "attitude":
            self._attitude_setpoints(np.array([track.R for track in self.tracks]))
        for i in self.own:
            if not self.tracks[i].lost and self.report.finite[i]:
                self.send_command(i)

    # --- failsafes ----------------------------------------------------------------------
    def _check_links(self, peers: bool = False) -> None:
        """Own vehicles: stale state or outside the arena -> lost, landed. With ``peers``
        (during the mission): a peer not heard for stale_after_s or landing -> lost."""
        now = self.now()
        arena = self.cfg.arena
        for i, track in enumerate(self.tracks):
            if track.lost:
                continue
            age = now - track.position_at
            if i not in self.links:
                if not peers:
                    continue
                reason = None
                if age > self.cfg.stale_after_s:
                    reason = f"peer not heard for {age:.2f} s"
                elif self.peer_phase[i] == pr.LANDING:
                    reason = "peer landing"
                if reason is not None:
                    track.lost = True
                    self.event(i + 1, f"{reason}: lost; an obstacle from now on")
                    self._lost_vehicles_as_obstacles()
                continue
            reason, hold = None, False
            if age > self.cfg.stale_after_s:
                reason = f"state {age:.2f} s old"
                hold = self.cfg.lost_action == "hold"
            elif arena is not None:
                margin = self.cfg.arena_margin_m
                lo, hi = np.asarray(arena[0]) - margin, np.asarray(arena[1]) + margin
                if np.any(track.x < lo) or np.any(track.x > hi):
                    reason = f"outside the arena at {np.round(track.x, 2).tolist()}"
            if reason is not None:
                track.lost = True
                action = "hold" if hold else "land"
                self.event(i + 1, f"{reason}: lost; commanded to {action}, an obstacle for the "
                                  "others")  # fmt: skip
                m = ml.mav
                if hold:  # the cylinder below also covers its own landing failsafe
                    self.links[i].mav.command_long_send(
                        self.system_ids[i], 1, m.MAV_CMD_DO_SET_MODE, 0,
                        m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ml.MAIN_MODE_AUTO,
                        ml.SUB_MODE_AUTO_LOITER, 0, 0, 0, 0,
                    )  # fmt: skip
                else:
                    self.links[i].mav.command_long_send(
                        self.system_ids[i], 1, m.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0
                    )
                if self.per_vehicle:
                    self.phase = pr.LANDING
                    self.announce()
                self._lost_vehicles_as_obstacles()

    def _lost_vehicles_as_obstacles(self) -> None:
        sc = self.scenario
        ds = float(sc.config.safety.safe_distance_m)
        # A vertical cylinder, not a sphere: the lost vehicle is landing straight down from
        # its last position, and the obstacle must cover that whole path.
        extra = [
            ("cylinder", self.tracks[j].x, 0.5 * ds + self.cfg.lost_margin_m)
            for j in range(self.n)
            if self.tracks[j].lost
        ]
        rows = static_barrier_table([], extra, ds, sc.metric)
        self.design = self.design._replace(
            barriers=np.ascontiguousarray(np.vstack([self.base_barriers, rows]))
        )
        self._sensing()

    def abort(self, reason: str) -> None:
        if self.abort_reason is None:
            self.abort_reason = reason
            self.event(None, f"abort: {reason}")
            self.phase = pr.LANDING

    # --- the flight ---------------------------------------------------------------------
    def fly(self) -> dict:
        """Connect, arm, take off, fly the mission, land; returns the flight summary."""
        handlers = {}

        def on_signal(signum, _frame):
            self.signal = signum
            self.abort(f"operator ({signal.Signals(signum).name})")

        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                handlers[sig] = signal.signal(sig, on_signal)
            except ValueError:  # not the main thread
                pass
        self.t0 = self.clock()  # event times count from the start of the flight
        self._next_heartbeat = 0.0
        try:
            self._connect()
            if self.abort_reason is None:
                self._arm_and_offboard()
            if self.abort_reason is None:
                self._take_off()
            if self.abort_reason is None:
                self._mission()
        finally:
            self._land_all()
            for sig, handler in handlers.items():
                signal.signal(sig, handler)
        return self.summary()

    def _connect(self) -> None:
        self.event(None, "waiting for every vehicle's heartbeat and state")
        start = self.now()
        own = [self.tracks[i] for i in self.own]
        while self.now() - start < self.cfg.heartbeat_timeout_s and self.abort_reason is None:
            self.heartbeats()
            self.poll()
            if all(np.isfinite(t.heartbeat_at) and np.isfinite(t.position_at) for t in own):
                self.event(None, "all vehicles heard")
                return
            time.sleep(0.02)
        missing = [i + 1 for i in self.own if not np.isfinite(self.tracks[i].position_at)]
        self.abort(
            f"no heartbeat or state from followers {missing} within "
            f"{self.cfg.heartbeat_timeout_s} s"
        )

    def _arm_and_offboard(self) -> None:
        self._holds = self._hold_targets()
        end = self.now() + self.cfg.prestream_s
        while self.now() < end:  # PX4 switches to OFFBOARD only while setpoints stream
            self.poll()
            self.heartbeats()
            self.hold_setpoints()
            time.sleep(1.0 / self.cfg.rate_hz)
        m = ml.mav
        for i in self.own:
            if not self.command(i, m.MAV_CMD_COMPONENT_ARM_DISARM, 1.0):
                self.abort(f"follower {i + 1} did not arm")
                return
            self.event(i + 1, "armed")
        for i in self.own:
            if not self.command(
                i, m.MAV_CMD_DO_SET_MODE, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ml.MAIN_MODE_OFFBOARD
            ):
                self.abort(f"follower {i + 1} refused OFFBOARD")
                return
            self.event(i + 1, "offboard")

    def _take_off(self) -> None:
        start = np.asarray(self.scenario.initial_position, float)
        if np.all(start[self.own, 2] <= 0.05):
            return  # the mission starts on the floor (its leaders take off)
        self._holds = [s.copy() for s in start]
        self.event(None, "taking off to the scenario's start")
        t_end = self.now() + self.cfg.takeoff_timeout_s
        own = [self.tracks[i] for i in self.own]
        while self.now() < t_end and self.abort_reason is None:
            self.poll()
            self.heartbeats()
            self.hold_setpoints()
            self._check_links()
            error = max(np.linalg.norm(t.x - start[i]) for i, t in zip(self.own, own, strict=True))
            if error < 0.15 and max(np.linalg.norm(t.v) for t in own) < 0.2:
                self.event(None, "at the start")
                return
            time.sleep(1.0 / self.cfg.rate_hz)
        if self.abort_reason is None:
            self.abort("take-off did not reach the start in time")

    def _wait_until(self, deadline: float) -> None:
        """Sleep until ``deadline`` (station time), reading each message as it arrives (so
        a state's arrival time, the state age at the tick and round trips are measured to
        the arrival, not to the next tick)."""
        # pymavlink's UDP and TCP links keep their socket as ``port``
        ports = (getattr(link, "port", None) for link in self.links.values())
        sockets = [port for port in ports if hasattr(port, "fileno")]
        if self.peers is not None:
            sockets.append(self.peers.sock)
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
                self.poll()

    def _agree_start(self) -> float | None:
        """Per-vehicle mode: hold at the start, announce it, and wait for every follower
        to do so; the mission starts at the latest announced time + start_lead_s (station
        time), the same instant for all. None if not all were ready in time (aborted)."""
        self.ready_at = self.clock()
        self.phase = pr.READY
        self.peer_ready[self.own[0]] = self.ready_at
        self.event(None, "at the start: waiting for every follower")
        end = self.now() + self.cfg.ready_timeout_s
        ready = ()
        while self.now() < end and self.abort_reason is None:
            self.poll()
            self.heartbeats()
            self.hold_setpoints()
            self._check_links()
            if any(self.tracks[i].lost for i in self.own):
                self.abort("own vehicle lost before the start")
                return None
            if any(self.peer_phase[j] == pr.LANDING for j in range(self.n) if j not in self.own):
                self.abort("a follower is landing before the start")
                return None
            ready = [j for j in range(self.n) if np.isfinite(self.peer_ready[j])]
            if len(ready) == self.n:
                start = float(self.peer_ready.max()) + self.cfg.start_lead_s - self.t0
                while self.now() < start and self.abort_reason is None:
                    self.poll()
                    self.heartbeats()
                    self.hold_setpoints()
                    time.sleep(0.002)
                return start
            time.sleep(0.01)
        if self.abort_reason is None:
            missing = sorted(set(range(1, self.n + 1)) - {j + 1 for j in ready})
            self.abort(f"followers {missing} not ready within {self.cfg.ready_timeout_s} s")
        return None

    def _mission(self) -> None:
        sc = self.scenario
        horizon = sc.config.time.horizon_s
        period = 1.0 / self.cfg.rate_hz
        start = self._agree_start() if self.per_vehicle else self.now()
        if start is None:
            return
        self.phase = pr.FLYING
        self._measuring = True  # round trips from now on
        if self.peers is not None:
            self.peers.recording = True
        x0 = np.array([t.x for t in self.tracks])
        v0 = np.array([t.v for t in self.tracks])
        self.eso[:, :, 0], self.eso[:, :, 1], self.eso[:, :, 2] = x0, v0, 0.0
        self.event(None, "mission start")
        last = None
        next_tick = start
        while self.abort_reason is None:
            now = self.now()
            t = now - start
            if t > horizon:
                break
            dt = period if last is None else now - last
            last = now
            self.poll()
            self.heartbeats()
            self._check_links(peers=True)
            if all(track.lost for track in self.tracks):
                self.abort("every vehicle lost")
                break
            x = np.array([track.x for track in self.tracks])
            v = np.array([track.v for track in self.tracks])
            began, began_s = time.perf_counter(), self.now()
            self._tick(t, dt, x, v)
            self.send_commands()
            self.announce()
            log = self.log
            log.compute.append(time.perf_counter() - began)
            log.t.append(t)
            log.dt.append(dt)
            log.x.append(x)
            log.v.append(v)
            log.u.append(self.u.copy())
            log.u_nominal.append(self.u_nominal.copy())
            log.delta_hat.append(self.eso[:, :, 2].copy())
            log.vhat.append(self.vhat.copy())
            log.modified.append(self.report.modified.copy())
            status = self.report.status.copy()
            status[[track.lost for track in self.tracks]] = NOT_FLOWN
            self.log.status.append(status)
            age = np.full(self.n, np.nan)
            for i in self.own:
                age[i] = began_s - self.tracks[i].position_at
            self.log.state_age.append(age)
            next_tick += period
            self._wait_until(next_tick)
        self._measuring = False
        if self.abort_reason is None:
            self.event(None, "mission end")
            self.phase = pr.DONE

    def _land_all(self) -> None:
        m = ml.mav
        if self.phase != pr.DONE:
            self.phase = pr.LANDING
        self.announce()
        for i in self.own:
            if self.tracks[i].armed or np.isfinite(self.tracks[i].heartbeat_at):
                self.links[i].mav.command_long_send(
                    self.system_ids[i], 1, m.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0
                )
        self.event(None, "landing every vehicle")
        end = self.now() + self.cfg.land_timeout_s
        while self.now() < end:
            self.poll()
            self.heartbeats()
            alive = [self.tracks[i] for i in self.own]
            alive = [t for t in alive if self.now() - t.heartbeat_at < 3.0]
            if not any(t.armed for t in alive):
                self.event(None, "all heard vehicles disarmed")
                return
            time.sleep(0.05)
        self.event(None, "land timeout: vehicles still armed")

    # --- the record ---------------------------------------------------------------------
    def summary(self, reference=None) -> dict:
        """The flight's metrics (:func:`safehull.station.record.flight_summary`)."""
        return flight_summary(self, reference)

    def result(self, reference=None):
        """The flight as a Result (:func:`safehull.station.record.flight_result`)."""
        return flight_result(self, reference)

    def close(self) -> None:
        for link in self.links.values():
            link.close()
        if self.peers is not None:
            self.peers.close()
