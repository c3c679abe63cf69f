"""A simulated PX4 vehicle on UDP: ``safehull vehicle-sim``.

It speaks MAVLink as a PX4 vehicle in offboard mode does, close enough for the ground
station to be tested against it unchanged:

- HEARTBEAT at 1 Hz (quadrotor, PX4 autopilot, armed flag, PX4 ``custom_mode``);
- COMMAND_LONG with COMMAND_ACK: arm/disarm (MAV_CMD_COMPONENT_ARM_DISARM), mode
  (MAV_CMD_DO_SET_MODE; OFFBOARD only while setpoints stream, as PX4 requires), land
  (MAV_CMD_NAV_LAND);
- SET_ATTITUDE_TARGET (quaternion + normalised thrust) and SET_POSITION_TARGET_LOCAL_NED
  (acceleration only, or position);
- its own failsafe: in OFFBOARD without a setpoint for ``offboard_timeout_s`` it lands
  (PX4's COM_OF_LOSS_T then its land action), and it disarms once landed;
- LOCAL_POSITION_NED and ATTITUDE_QUATERNION (or, with ``state_messages="odometry"``,
  ODOMETRY with the velocity in BODY_FRD as PX4 streams it) at ``state_rate_hz``;
- TIMESYNC: a request (tc1 = 0) is answered with its ts1 echoed, as PX4 does;
- VISION_POSITION_ESTIMATE and ODOMETRY from a motion-capture forwarder are counted and
  kept (ENU, FLU) in ``vision``: the simulator flies on its own truth (no EKF).

It flies safehull's rigid-body model (1) in real time at 1 kHz, with the scenario's
vehicle, attitude loop and drag. Its own position controller (holds, position setpoints,
landing) is a PD law through the same attitude map (3)-(4). The link can be degraded:
a delay with jitter and a loss rate both ways, and ``kill_link_at_s`` cuts it for good.
The two faults in time (the cut and ``kill_state_at_s``) count from the vehicle's first
entry into OFFBOARD, its flight's start as the vehicle knows it: counted from the process's
start they would land before the mission on a machine slow to start the station.
"""

from __future__ import annotations

import time

import numpy as np

from safehull.control.attitude import collective_thrust, desired_attitude
from safehull.plant.rigid_body import (
    hover_rotor_speed,
)
from safehull.station import mavlink as ml
from safehull.station.faults import DelayLine, LinkFaults
from safehull.station.vehicle_model import Body, fly_steps, make_body_work

__all__ = ["LinkFaults", "SimulatedVehicle"]

DISARMED, ARMED_IDLE, OFFBOARD, LANDING, HOLD = range(5)
_MODE_NAMES = {
    DISARMED: "disarmed",
    ARMED_IDLE: "armed",
    OFFBOARD: "offboard",
    LANDING: "land",
    HOLD: "hold",
}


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
    kill_state_at_s : s after the first entry into OFFBOARD, no state messages (None: never)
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
        state_rate_hz=50.0,
        offboard_timeout_s=0.5,
        signing_key=None,
        attitude_every=1,
        state_messages="local_position",
        kill_state_at_s=None,
    ):
        self.link = ml.open_link(endpoint, system_id, 1, signing_key)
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
        self.state_period = 1.0 / state_rate_hz
        self.state_messages = state_messages
        self.kill_state_at_s = kill_state_at_s  # from then on no state messages (a fault)
        self.vision: list = []  # (sample time s, x ENU, R FLU->ENU) of each pose received
        self.offboard_timeout = offboard_timeout_s
        self.attitude_every = attitude_every
        self.x = np.asarray(initial_position, float).copy()
        self.v = np.zeros(3)
        self.R = np.array(
            [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
        )
        self.omega = np.zeros(3)
        grounded = self.x[2] <= 0.0
        spin = vehicle.rotor_speed_min if grounded else hover_rotor_speed(vehicle, self.g)
        self.rotors = np.full(4, spin)
        self.rotor_cmd = self.rotors.copy()
        self.R_d = self.R.copy()
        self.thrust = vehicle.thrust_min if grounded else self.hover_force
        self.body = Body(self.x, self.v, self.R, self.omega, self.rotors, self.rotor_cmd)
        self.work = make_body_work()
        self.state = DISARMED if grounded else HOLD
        self.hold_at = self.x.copy()
        self.target = None  # ("attitude", R_d, thrust) | ("acceleration", a) | ("position", p)
        self.last_setpoint = -np.inf
        self.events: list[tuple[float, str]] = []
        self.t0 = None
        self.offboard_since = None  # link time of the first OFFBOARD: the faults' epoch
        self.inbox = DelayLine(self.faults, self.rng, epoch=None)  # incoming, delayed
        self.outbox = DelayLine(self.faults, self.rng, epoch=None)
        self.peer_address = None

    # --- the link -------------------------------------------------------------------
    def now(self) -> float:
        return time.monotonic() - self.t0

    def send(self, msg) -> None:
        self.outbox.push(self.now(), msg)

    def _flush(self, t: float) -> None:
        for msg in self.outbox.due(t):
            try:  # udpin: no-op until the station has been heard (it speaks first)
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

    # --- PX4's behaviour ------------------------------------------------------------
    def _event(self, t: float, text: str) -> None:
        self.events.append((round(t, 3), text))
        self.send(ml.mav.MAVLink_statustext_message(6, text.encode()[:50]))

    def _ack(self, command: int, result: int) -> None:
        self.send(ml.mav.MAVLink_command_ack_message(command, result, 0, 0, 0, 0))

    def _handle(self, msg, t: float) -> None:
        kind = msg.get_type()
        if kind == "TIMESYNC" and msg.tc1 == 0:
            self.send(ml.mav.MAVLink_timesync_message(time.monotonic_ns(), msg.ts1))
            return
        if kind == "VISION_POSITION_ESTIMATE":
            self.vision.append((msg.usec * 1e-6, *ml.pose_from_vision(msg)))
            return
        if kind == "ODOMETRY":
            state = ml.state_from_odometry(msg)
            if state is not None:
                self.vision.append((msg.time_usec * 1e-6, state[0], state[2]))
            return
        if kind == "SET_ATTITUDE_TARGET" and msg.target_system == self.system_id:
            R_d = ml.attitude_from_setpoint(msg.q)
            force = ml.thrust_from_setpoint(msg.thrust, self.hover_force, self.hover_thrust)
            self.target = ("attitude", R_d, force)
            self.last_setpoint = t
        elif kind == "SET_POSITION_TARGET_LOCAL_NED" and msg.target_system == self.system_id:
            if msg.type_mask == ml.ACCELERATION_ONLY:
                self.target = ("acceleration", ml.ned_to_enu([msg.afx, msg.afy, msg.afz]))
            else:
                self.target = ("position", ml.ned_to_enu([msg.x, msg.y, msg.z]))
            self.last_setpoint = t
        elif kind == "COMMAND_LONG" and msg.target_system == self.system_id:
            self._command(msg, t)

    def _command(self, msg, t: float) -> None:
        m = ml.mav
        c = msg.command
        if c == m.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 >= 0.5:
                if self.state == DISARMED:
                    self.state = ARMED_IDLE
                    self.hold_at = self.x.copy()
                    self._event(t, "armed")
                self._ack(c, m.MAV_RESULT_ACCEPTED)
            else:
                if self.x[2] <= 0.02 or msg.param2 == 21196:  # on the ground, or forced
                    self.state = DISARMED
                    self._event(t, "disarmed")
                    self._ack(c, m.MAV_RESULT_ACCEPTED)
                else:
                    self._ack(c, m.MAV_RESULT_DENIED)
        elif c == m.MAV_CMD_DO_SET_MODE:
            main = int(msg.param2)
            if main == ml.MAIN_MODE_OFFBOARD:
                streaming = t - self.last_setpoint < self.offboard_timeout
                if streaming and self.state != DISARMED:
                    self.state = OFFBOARD
                    self._event(t, "offboard")
                    if self.offboard_since is None:
                        self.offboard_since = self.inbox.epoch = self.outbox.epoch = t
                    self._ack(c, m.MAV_RESULT_ACCEPTED)
                else:  # PX4 refuses offboard without a setpoint stream (or disarmed)
                    self._ack(c, m.MAV_RESULT_TEMPORARILY_REJECTED)
            elif main in (ml.MAIN_MODE_POSCTL, ml.MAIN_MODE_AUTO) and self.state != DISARMED:
                if main == ml.MAIN_MODE_AUTO and int(msg.param3) == ml.SUB_MODE_AUTO_LAND:
                    self.state = LANDING
                else:
                    self.state, self.hold_at = HOLD, self.x.copy()
                self._ack(c, m.MAV_RESULT_ACCEPTED)
            else:
                self._ack(c, m.MAV_RESULT_DENIED)
        elif c == m.MAV_CMD_NAV_LAND:
            if self.state != DISARMED:
                self.state = LANDING
                self._event(t, "landing")
            self._ack(c, m.MAV_RESULT_ACCEPTED)
        else:
            self._ack(c, m.MAV_RESULT_UNSUPPORTED)

    def _custom_mode(self) -> int:
        if self.state == OFFBOARD:
            return ml.px4_custom_mode(ml.MAIN_MODE_OFFBOARD)
        if self.state == LANDING:
            return ml.px4_custom_mode(ml.MAIN_MODE_AUTO, ml.SUB_MODE_AUTO_LAND)
        if self.state == HOLD:
            return ml.px4_custom_mode(ml.MAIN_MODE_AUTO, ml.SUB_MODE_AUTO_LOITER)
        return ml.px4_custom_mode(ml.MAIN_MODE_POSCTL)

    def _heartbeat(self) -> None:
        m = ml.mav
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.state != DISARMED:
            base |= m.MAV_MODE_FLAG_SAFETY_ARMED
        status = m.MAV_STATE_ACTIVE if self.state != DISARMED else m.MAV_STATE_STANDBY
        self.send(
            m.MAVLink_heartbeat_message(
                m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, base, self._custom_mode(), status, 3
            )
        )

    def _send_state(self, t: float) -> None:
        k, since = self.kill_state_at_s, self.offboard_since
        if k is not None and since is not None and t - since >= k:
            return
        m = ml.mav
        if self.state_messages == "odometry":
            x, y, z, q, vx, vy, vz, child = ml.odometry_fields(self.x, self.v, self.R)
            wx, wy, wz = map(float, self.omega * np.array([1.0, -1.0, -1.0]))  # FLU -> FRD
            nan21 = [float("nan")] + [0.0] * 20
            self.send(m.MAVLink_odometry_message(
                int(t * 1e6), ml.FRAME_LOCAL_NED, child, x, y, z, q, vx, vy, vz, wx, wy, wz,
                nan21, nan21, 0, 0, 0,
            ))  # fmt: skip
            return
        pos, vel, q = ml.state_to_messages(self.x, self.v, self.R)
        ms = int(t * 1000) & 0xFFFFFFFF
        self.send(m.MAVLink_local_position_ned_message(ms, *map(float, pos), *map(float, vel)))
        body_rates = self.omega * np.array([1.0, -1.0, -1.0])  # FLU -> FRD
        self.send(
            m.MAVLink_attitude_quaternion_message(ms, *map(float, q), *map(float, body_rates))
        )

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
        if self.state == OFFBOARD and t - self.last_setpoint > self.offboard_timeout:
            self.state = LANDING
            self._event(t, "offboard setpoints lost: landing")
        if self.state == DISARMED:
            self.R_d[:] = self.R
            self.thrust = 0.0
            self.rotors[:] = 0.0
            self.rotor_cmd[:] = 0.0
        elif self.state == OFFBOARD and self.target is not None:
            kind = self.target[0]
            if kind == "attitude":
                self.R_d[:] = self.target[1]
                self.thrust = float(np.clip(self.target[2], self.vp.thrust_min, self.vp.thrust_max))
            elif kind == "acceleration":
                self._acceleration_command(self.target[1])
            else:
                self._position_command(self.target[1])
        elif self.state == LANDING:
            down = np.array([self.x[0], self.x[1], self.x[2] - 0.5])
            a = 1.5 * (down[:2] - self.x[:2]) - 2.5 * self.v[:2]
            self._acceleration_command(np.array([a[0], a[1], 2.0 * (-0.5 - self.v[2])]))
        elif self.state in (HOLD, ARMED_IDLE):
            if self.state == ARMED_IDLE and self.x[2] <= 0.0:
                self.R_d[:] = self.R
                self.thrust = self.vp.thrust_min
            else:
                self._position_command(self.hold_at)

    # --- the real-time loop ---------------------------------------------------------
    def run(self, duration_s: float = np.inf, dt: float = 0.001, tick_s: float = 0.002) -> None:
        """Fly in real time until ``duration_s`` (or for ever)."""
        self.t0 = time.monotonic()
        sim_t = 0.0
        next_state = next_heartbeat = 0.0
        while sim_t < duration_s:
            t = self.now()
            self._receive(t)
            self._update_command(t)
            steps = int((t - sim_t) / dt)
            if steps > 0:
                steps = min(steps, 200)  # behind by more than 0.2 s: let time slip
                if self.state != DISARMED:
                    resting = fly_steps(steps, dt, self.attitude_every, self.body, self.R_d,
                                        self.thrust, self.vp, self.gravity, self.drag,
                                        self.work)  # fmt: skip
                    if self.state == LANDING and resting:
                        self.state = DISARMED
                        self._event(t, "landed: disarmed")
                sim_t = max(sim_t + steps * dt, t - 0.2)
            # Missed slots are skipped, not sent in a burst (a stalled process would
            # otherwise flood the link on resuming, as a real autopilot does not).
            if t >= next_heartbeat:
                self._heartbeat()
                next_heartbeat = max(next_heartbeat + 1.0, t)
            if t >= next_state:
                self._send_state(t)
                next_state = max(next_state + self.state_period, t)
            self._flush(t)
            time.sleep(tick_s)

    def close(self) -> None:
        self.link.close()
