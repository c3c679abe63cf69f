"""A simulated PX4 vehicle on UDP: ``safehull vehicle-sim``.

It behaves on the wire as a PX4 v1.15 multicopter's onboard MAVLink instance does, so that
the ground station, MAVSDK or any other PX4 client meets the same vehicle it would fly:

- HEARTBEAT at 1 Hz: quadrotor, PX4 autopilot, ``base_mode`` with the armed flag and the
  per-mode flags PX4 sets, PX4's ``custom_mode`` (POSCTL, OFFBOARD, AUTO.LOITER/LAND/
  TAKEOFF), system status STANDBY or ACTIVE;
- PX4's onboard-mode streams at its rates (:mod:`~safehull.station.px4_telemetry`:
  SYS_STATUS, EXTENDED_SYS_STATE, BATTERY_STATUS, HOME_POSITION, ATTITUDE, ...), rates set
  by SET_MESSAGE_INTERVAL, one message on REQUEST_MESSAGE, AUTOPILOT_VERSION; every
  command answered with a COMMAND_ACK to its sender (:mod:`~safehull.station.px4_commands`);
- OFFBOARD as PX4 takes it: only while setpoints stream (SET_ATTITUDE_TARGET, or
  SET_POSITION_TARGET_LOCAL_NED with acceleration only or position only), armed or not
  (arming in OFFBOARD is allowed); without a setpoint for COM_OF_LOSS_T (1 s) the offboard
  loss action (COM_OBL_RC_ACT: land, or hold); auto-disarm COM_DISARM_LAND (2 s) after
  landing and COM_DISARM_PRFLT (10 s) after arming without a take-off;
- PING requests answered, TIMESYNC requests answered (tc1 its clock, ts1 echoed) and sent;
- motion capture in: VISION_POSITION_ESTIMATE and ODOMETRY (pose in LOCAL_NED or
  LOCAL_FRD, the frame MAVSDK sends; LOCAL_FRD is taken as aligned with north, the lab's
  motion capture aligned to the vehicle's heading reference) counted and kept (ENU, FLU)
  in ``vision``: the simulator flies on its own truth (no EKF).

It sends to every client that has spoken to it (a station and a MAVSDK script beside it
both hear it; a PX4 UDP instance answers its one partner, a second client takes a second
instance) and, with ``remote_port``, to that port on its host before anyone has (PX4's
``mavlink start -o``), so a client that only listens (MAVSDK's ``udpin://``) finds it.

It flies safehull's rigid-body model (1) in real time at 1 kHz, with the scenario's
vehicle, attitude loop and drag. Its own position controller (holds, position setpoints,
take-off and landing) is a PD law through the same attitude map (3)-(4). The link can be
degraded: a delay with jitter and a loss rate both ways, and ``kill_link_at_s`` cuts it for
good. The two faults in time (the cut and ``kill_state_at_s``) count from the vehicle's
first entry into OFFBOARD, its flight's start as the vehicle knows it.
"""

from __future__ import annotations

import select
import time
import uuid
from dataclasses import dataclass

import numpy as np

from safehull.control.attitude import collective_thrust, desired_attitude
from safehull.plant.rigid_body import hover_rotor_speed
from safehull.station import mavlink as ml
from safehull.station.faults import DelayLine, LinkFaults
from safehull.station.freshness import SenderClocks
from safehull.station.px4_commander import LAND, OFFBOARD, TAKEOFF, Commander, Px4Params
from safehull.station.px4_commands import handle_command
from safehull.station.px4_telemetry import BUILDERS, ONBOARD_RATES_HZ, STATE_ONLY, StreamSchedule
from safehull.station.vehicle_model import Body, fly_steps, make_body_work

__all__ = ["Battery", "LinkFaults", "Px4Params", "SimulatedVehicle"]


@dataclass
class Battery:
    """A 4S LiPo pack drawn by the thrust: voltage linear in the charge left, 4.2 to 3.5 V
    per cell; current proportional to thrust (``hover_current_a`` at hover)."""

    cells: int = 4
    capacity_mah: float = 5000.0
    hover_current_a: float = 12.0
    consumed_mah: float = 0.0
    current_a: float = 0.0

    @property
    def remaining_percent(self) -> float:
        return float(np.clip(100.0 * (1.0 - self.consumed_mah / self.capacity_mah), 0.0, 100.0))

    @property
    def voltage_v(self) -> float:
        return self.cells * (3.5 + 0.7 * self.remaining_percent / 100.0)

    def draw(self, thrust_fraction: float, armed: bool, dt: float) -> None:
        self.current_a = self.hover_current_a * thrust_fraction if armed else 0.3
        self.consumed_mah += self.current_a * dt / 3.6


class SimulatedVehicle:
    """One simulated PX4 vehicle listening on ``udpin:HOST:PORT``.

    Parameters
    ----------
    endpoint : str, e.g. ``udpin:127.0.0.1:14601``
    system_id : int, its MAVLink system id
    vehicle : VehicleParams (the scenario's rigid body)
    initial_position : (3,) ENU, m
    drag : (3,) rho; gravity : float, m/s^2
    hover_thrust : its MPC_THR_HOVER (normalised thrust at hover)
    faults : LinkFaults (its cut counts from the first entry into OFFBOARD)
    state_rate_hz : the state messages' rate (None: PX4's, 30 Hz position, 50 Hz attitude)
    state_messages : "local_position" (LOCAL_POSITION_NED and ATTITUDE_QUATERNION) or
        "odometry" (ODOMETRY alone) carry the state at ``state_rate_hz``
    streams : "px4" (PX4's onboard-mode streams beside the state) or "state" (no others)
    kill_state_at_s : s after the first entry into OFFBOARD, no state messages (None: never)
    remote_port : where it sends before anyone has spoken to it (None: nowhere)
    px4 : Px4Params
    max_setpoint_age_s : a setpoint older than this at arrival is refused (None: none is);
        its age is the stamp (``time_boot_ms``) against the sender's clock, estimated from
        the TIMESYNC answers to the vehicle's own requests (PX4 does that estimate, but takes
        a setpoint on arrival: this check is safehull's); a sender whose clock is not synced
        yet, or whose stamps are on another clock (off by more than 10 s), is not checked
    """

    def __init__(
        self,
        endpoint,
        system_id,
        vehicle,
        initial_position,
        drag=(0.0, 0.0, 0.0),
        gravity=9.8,
        yaw=0.0,
        hover_thrust=0.5,
        faults=None,
        state_rate_hz=None,
        signing_key=None,
        attitude_every=1,
        state_messages="local_position",
        kill_state_at_s=None,
        streams="px4",
        remote_port=None,
        px4=None,
        max_setpoint_age_s=0.1,
    ):
        self.link = ml.open_link(endpoint, system_id, 1, signing_key)
        if remote_port is not None:  # PX4's -o: its partner before anyone has spoken
            partner = (endpoint.split(":")[1], int(remote_port))
            self.link.clients.add(partner)  # pymavlink's udpin sends to every client heard
            self.link.clients_last_alive[partner] = time.time()
        self.system_id = system_id
        self.vp = vehicle
        self.g = float(gravity)
        self.gravity = np.array([0.0, 0.0, -self.g])
        self.drag = np.asarray(drag, float)
        self.yaw = float(yaw)
        self.hover_thrust = float(hover_thrust)
        self.hover_force = vehicle.mass * self.g
        self.faults = faults or LinkFaults()
        self.rng = np.random.default_rng(self.faults.seed + system_id)
        self.streams = StreamSchedule(_stream_rates(streams, state_messages, state_rate_hz))
        self.kill_state_at_s = kill_state_at_s  # from then on no state messages (a fault)
        self.vision: list = []  # (sample time s, x ENU, R FLU->ENU) of each pose received
        self.attitude_every = attitude_every
        self.x = np.asarray(initial_position, float).copy()
        self.v = np.zeros(3)
        self.R = np.array(
            [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
        )
        self.omega = np.zeros(3)
        on_ground = bool(self.x[2] <= 0.0)
        spin = vehicle.rotor_speed_min if on_ground else hover_rotor_speed(vehicle, self.g)
        self.rotors = np.full(4, spin)
        self.rotor_cmd = self.rotors.copy()
        self.R_d = self.R.copy()
        self.thrust = vehicle.thrust_min if on_ground else self.hover_force
        self.body = Body(self.x, self.v, self.R, self.omega, self.rotors, self.rotor_cmd)
        self.work = make_body_work()
        self.cmd = Commander(px4 or Px4Params(), self.x, on_ground, self.event)
        self.battery = Battery()
        self.flight_uuid = uuid.uuid4().int & 0xFFFFFFFFFFFFFFFF
        self.ping_seq = 0
        self.target = None  # ("attitude", R_d, thrust) | ("acceleration", a) | ("position", p)
        self.max_setpoint_age_s = max_setpoint_age_s
        self.clocks = SenderClocks()  # the senders' clocks, from TIMESYNC answers
        self.setpoint_age_ms = float("nan")  # of the newest setpoint taken
        self.stale_setpoints = 0
        self.report_stale = False  # NAMED_VALUE_FLOAT alternates SP_AGE and SP_STALE
        self.events: list[tuple[float, str]] = []
        self.t0 = None
        self.inbox = DelayLine(self.faults, self.rng, epoch=None)  # incoming, delayed
        self.outbox = DelayLine(self.faults, self.rng, epoch=None)

    # --- the link -------------------------------------------------------------------
    def now(self) -> float:
        return time.monotonic() - self.t0

    def send(self, msg) -> None:
        self.outbox.push(self.now(), msg)

    def _flush(self, t: float) -> None:
        for msg in self.outbox.due(t):
            try:  # udpin: no-op until someone has been heard (or remote_port)
                self.link.mav.send(msg)
            except OSError:
                pass

    def _receive(self, t: float) -> None:
        while True:
            try:
                msg = self.link.recv_match(blocking=False)
            except (OSError, ConnectionError):
                msg = None
            if msg is None:
                break
            if msg.get_type() != "BAD_DATA":
                self.inbox.push(t, msg)
        for msg in self.inbox.due(t):
            self._handle(msg, t)

    def event(self, t: float, text: str) -> None:
        self.events.append((round(t, 3), text))
        self.send(ml.mav.MAVLink_statustext_message(6, text.encode()[:50]))

    def ack(self, request, command: int, result: int) -> None:
        """COMMAND_ACK addressed to the request's sender, as PX4 addresses it."""
        self.send(ml.mav.MAVLink_command_ack_message(
            command, result, 0, 0, request.get_srcSystem(), request.get_srcComponent()
        ))  # fmt: skip

    # --- what it is told --------------------------------------------------------------
    def _for_me(self, msg) -> bool:
        return msg.target_system in (0, self.system_id)

    def _handle(self, msg, t: float) -> None:
        kind = msg.get_type()
        if kind == "TIMESYNC":
            if msg.tc1 == 0:  # answered at once, as PX4's receiver thread does: the round
                # trip measures the link, not this loop's physics and streams
                self.send(ml.mav.MAVLink_timesync_message(time.monotonic_ns(), msg.ts1))
                self._flush(self.now())
            else:  # an answer to its own request: the sender's clock against its own
                self.clocks.answer(msg.get_srcSystem(), msg.tc1, msg.ts1)
        elif kind == "PING":
            if msg.target_system == 0 and msg.target_component == 0:  # a request
                self.send(ml.mav.MAVLink_ping_message(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                ))  # fmt: skip
        elif kind == "VISION_POSITION_ESTIMATE":
            self.vision.append((msg.usec * 1e-6, *ml.pose_from_vision(msg)))
        elif kind == "ODOMETRY":
            state = ml.state_from_odometry(msg)
            if state is not None:
                self.vision.append((msg.time_usec * 1e-6, state[0], state[2]))
        elif kind.startswith("SET_") and msg.target_system == self.system_id and self._stale(msg):
            return
        elif kind == "SET_ATTITUDE_TARGET" and msg.target_system == self.system_id:
            R_d = ml.attitude_from_setpoint(msg.q)
            force = ml.thrust_from_setpoint(msg.thrust, self.hover_force, self.hover_thrust)
            self.target = ("attitude", R_d, force)
            self.cmd.last_setpoint = t
        elif kind == "SET_POSITION_TARGET_LOCAL_NED" and msg.target_system == self.system_id:
            if msg.type_mask == ml.ACCELERATION_ONLY:
                self.target = ("acceleration", ml.ned_to_enu([msg.afx, msg.afy, msg.afz]))
            else:
                self.target = ("position", ml.ned_to_enu([msg.x, msg.y, msg.z]))
            self.cmd.last_setpoint = t
        elif kind in ("COMMAND_LONG", "COMMAND_INT") and self._for_me(msg):
            handle_command(self, msg, t)
            if self.cmd.offboard_since is not None and self.inbox.epoch is None:
                self.inbox.epoch = self.outbox.epoch = self.cmd.offboard_since

    def throttle(self) -> float:
        return ml.normalised_thrust(self.thrust, self.hover_force, self.hover_thrust)

    def _stale(self, msg) -> bool:
        """Whether a setpoint is older than ``max_setpoint_age_s`` (and so refused)."""
        age_ms = self.clocks.age_ms(msg.get_srcSystem(), msg.time_boot_ms)
        if self.max_setpoint_age_s is None or age_ms is None:
            return False
        if age_ms > self.max_setpoint_age_s * 1e3:
            self.stale_setpoints += 1
            return True
        self.setpoint_age_ms = max(age_ms, 0.0)
        return False

    def position_target(self) -> np.ndarray:
        if self.cmd.mode == OFFBOARD and self.target is not None and self.target[0] == "position":
            return self.target[1]
        return self.cmd.hold_at

    def _heartbeat(self) -> None:
        m = ml.mav
        status = m.MAV_STATE_ACTIVE if self.cmd.armed else m.MAV_STATE_STANDBY
        self.send(m.MAVLink_heartbeat_message(
            m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, self.cmd.base_mode(),
            self.cmd.custom_mode(), status, 3,
        ))  # fmt: skip

    def _send_streams(self, t: float) -> None:
        k, since = self.kill_state_at_s, self.cmd.offboard_since
        state_dead = k is not None and since is not None and t - since >= k
        for name in self.streams.due(t):
            if state_dead and name in STATE_ONLY:
                continue
            self.send(BUILDERS[name](self, t))

    def _position_command(self, target: np.ndarray) -> None:
        """A PD position law (a PX4-like position controller) through (3)-(4)."""
        a = 1.5 * (target - self.x) - 2.5 * self.v
        a = np.clip(a, -3.0, 3.0)
        self._acceleration_command(a)

    def _acceleration_command(self, a: np.ndarray) -> None:
        u = np.asarray(a, float) - self.gravity
        desired_attitude(u, self.vp.mass, self.yaw, self.vp.tilt_max, self.R_d)
        self.thrust, _ = collective_thrust(
            u, self.vp.mass, self.R, self.vp.thrust_min, self.vp.thrust_max
        )

    def _update_command(self, t: float) -> None:
        cmd = self.cmd
        cmd.failsafes(t)
        if not cmd.armed:
            self.R_d[:] = self.R
            self.thrust = 0.0
            self.rotors[:] = 0.0
            self.rotor_cmd[:] = 0.0
        elif cmd.mode == OFFBOARD and self.target is not None:
            kind = self.target[0]
            if kind == "attitude":
                self.R_d[:] = self.target[1]
                self.thrust = float(np.clip(self.target[2], self.vp.thrust_min, self.vp.thrust_max))
            elif kind == "acceleration":
                self._acceleration_command(self.target[1])
            else:
                self._position_command(self.target[1])
        elif cmd.mode == LAND:
            a = 1.5 * (cmd.hold_at[:2] - self.x[:2]) - 2.5 * self.v[:2]
            down = 2.0 * (-cmd.px4.land_speed - self.v[2])
            self._acceleration_command(np.array([a[0], a[1], down]))
        elif cmd.on_ground and cmd.hold_at[2] <= 0.05 and cmd.mode != TAKEOFF:
            self.R_d[:] = self.R  # armed on the ground, holding: idle
            self.thrust = self.vp.thrust_min
        else:
            self._position_command(cmd.hold_at)

    # --- the real-time loop ---------------------------------------------------------
    def run(self, duration_s: float = np.inf, dt: float = 0.001, tick_s: float = 0.002) -> None:
        """Fly in real time until ``duration_s`` (or for ever): the physics and the streams
        every ``tick_s``; a message is read (and a TIMESYNC answered) at once when it arrives,
        as by PX4's MAVLink receiver thread, without a tick of its own."""
        sockets = [self.link.port] if hasattr(self.link.port, "fileno") else []
        self.t0 = time.monotonic()
        sim_t = 0.0
        next_heartbeat = next_tick = 0.0
        while sim_t < duration_s:
            t = self.now()
            self._receive(t)
            if t < next_tick:  # woken by a message: read it, send what is due, wait on
                self._flush(t)
                self._wait(sockets, next_tick - t)
                continue
            next_tick = t + tick_s
            self._update_command(t)
            steps = int((t - sim_t) / dt)
            if steps > 0:
                steps = min(steps, 200)  # behind by more than 0.2 s: let time slip
                if self.cmd.armed or not self.cmd.on_ground:  # disarmed in the air: it falls
                    resting = fly_steps(steps, dt, self.attitude_every, self.body, self.R_d,
                                        self.thrust, self.vp, self.gravity, self.drag,
                                        self.work)  # fmt: skip
                    self.cmd.ground_contact(t, resting)
                self.battery.draw(self.throttle() / self.hover_thrust, self.cmd.armed, steps * dt)
                sim_t = max(sim_t + steps * dt, t - 0.2)
            # Missed slots are skipped, not sent in a burst (a stalled process would
            # otherwise flood the link on resuming, as a real autopilot does not).
            if t >= next_heartbeat:
                self._heartbeat()
                next_heartbeat = max(next_heartbeat + 1.0, t)
            self._send_streams(t)
            self._flush(t)
            self._wait(sockets, max(0.0, next_tick - self.now()))

    @staticmethod
    def _wait(sockets, tick_s: float) -> None:
        try:
            if sockets:
                select.select(sockets, [], [], tick_s)
            else:
                time.sleep(tick_s)
        except (OSError, ValueError):  # a closed socket: sleep out the tick
            time.sleep(tick_s)

    def close(self) -> None:
        self.link.close()


def _stream_rates(streams: str, state_messages: str, state_rate_hz) -> dict[str, float]:
    """The stream table: PX4's onboard mode (or the state alone), the state messages at
    ``state_rate_hz`` where given, and the state message kind not chosen off."""
    if streams not in ("px4", "state"):
        raise ValueError(f"streams must be 'px4' or 'state', not {streams!r}")
    rates = dict(ONBOARD_RATES_HZ) if streams == "px4" else {}
    state = ("ODOMETRY",) if state_messages == "odometry" else STATE_ONLY[:2]
    for name in STATE_ONLY:
        if name in state:
            rates[name] = float(state_rate_hz or ONBOARD_RATES_HZ[name])
        elif state_messages == "odometry" or streams == "state":
            rates.pop(name, None)
    return rates
