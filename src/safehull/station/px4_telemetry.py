"""What a simulated PX4 vehicle streams, and how often: PX4's MAVLink "onboard" mode.

PX4 (v1.15, the stable line these defaults follow) runs one MAVLink instance per link;
the instance a companion computer or an offboard API talks to is started in ``onboard``
mode (``mavlink start -m onboard``), which streams the messages of :data:`ONBOARD_RATES_HZ`
at those rates. A client changes a rate with MAV_CMD_SET_MESSAGE_INTERVAL (interval in us;
-1 stops the stream, 0 restores the default) and asks for one message once with
MAV_CMD_REQUEST_MESSAGE; both act on the schedule here (:class:`StreamSchedule`).

The simulated vehicle has no GPS and no barometer of its own: it flies on its true state
(the motion-capture lab's case, PX4's EKF2 fusing vision), so SYS_STATUS reports gyro,
accelerometer, magnetometer, vision position and the pre-arm check present, enabled and
healthy, and no GPS: the global position stays unknown, as on an indoor PX4 without a
global origin (MAVSDK's ``health.is_global_position_ok`` is False there too).

Each builder takes the vehicle (:class:`~safehull.station.vehicle_sim.SimulatedVehicle`)
and its link time ``t`` (s since it started, PX4's boot time) and returns one message.
"""

from __future__ import annotations

import time

import numpy as np

from safehull.station import mavlink as ml

#: Message name -> rate (Hz) of PX4's onboard-mode MAVLink instance, for the messages a
#: vehicle without GPS, camera, gimbal, distance sensor or ESC telemetry has to send.
ONBOARD_RATES_HZ = {
    "TIMESYNC": 10.0,
    "HIGHRES_IMU": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ATTITUDE": 100.0,
    "ALTITUDE": 10.0,
    "ODOMETRY": 30.0,
    "ATTITUDE_QUATERNION": 50.0,
    "ATTITUDE_TARGET": 10.0,
    "BATTERY_STATUS": 0.5,
    "ESTIMATOR_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 5.0,
    "HOME_POSITION": 0.5,
    "PING": 1.0,
    "POSITION_TARGET_LOCAL_NED": 10.0,
    "SYS_STATUS": 5.0,
    "SYSTEM_TIME": 1.0,
    "VFR_HUD": 10.0,
    "VIBRATION": 0.5,
    "NAMED_VALUE_FLOAT": 10.0,
}

#: The state messages alone (``streams = "state"``): what the station needs, no more.
STATE_ONLY = ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ODOMETRY")

_SENSORS = 0
if ml.mav is not None:
    m = ml.mav
    _SENSORS = (
        m.MAV_SYS_STATUS_SENSOR_3D_GYRO
        | m.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | m.MAV_SYS_STATUS_SENSOR_3D_MAG
        | m.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        | m.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        | m.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        | m.MAV_SYS_STATUS_PREARM_CHECK
    )


class StreamSchedule:
    """When each stream is next due; rates changed by SET_MESSAGE_INTERVAL.

    Parameters
    ----------
    rates_hz : dict, message name -> default rate (Hz); a rate of 0 is a stream that is off
    """

    def __init__(self, rates_hz: dict[str, float]):
        self.defaults = dict(rates_hz)
        self.period = {k: 1.0 / r for k, r in rates_hz.items() if r > 0.0}
        self.next_at = dict.fromkeys(self.period, 0.0)

    def set_interval(self, name: str, interval_us: float, t: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 stops the stream, 0 restores its default."""
        if interval_us < 0:
            self.period.pop(name, None)
            self.next_at.pop(name, None)
            return
        if interval_us == 0:
            rate = self.defaults.get(name, 0.0)
            if rate <= 0.0:
                self.period.pop(name, None)
                self.next_at.pop(name, None)
                return
            period = 1.0 / rate
        else:
            period = interval_us * 1e-6
        self.period[name] = period
        self.next_at[name] = t

    def interval_us(self, name: str) -> int:
        """MESSAGE_INTERVAL's answer: the interval in us, -1 if the stream is off."""
        period = self.period.get(name)
        return -1 if period is None else int(round(period * 1e6))

    def due(self, t: float) -> list[str]:
        """The streams due at ``t``; each is then scheduled one period on, and a stream
        that fell behind (a stalled process) skips its missed slots instead of bursting."""
        out = []
        for name, at in self.next_at.items():
            if t >= at:
                out.append(name)
                self.next_at[name] = max(at + self.period[name], t)
        return out


def _rates_frd(v) -> tuple[float, float, float]:
    """The body rates in FRD (rad/s) of the vehicle's FLU ones."""
    p, q, r = v.omega
    return float(p), float(-q), float(-r)


def _boot_ms(t: float) -> int:
    return int(t * 1000) & 0xFFFFFFFF


def _usec(t: float) -> int:
    return int(t * 1e6)


def sys_status(v, t):
    """SYS_STATUS: the sensors, the pre-arm check, the battery (cV to mV, cA)."""
    battery = v.battery
    return ml.mav.MAVLink_sys_status_message(
        _SENSORS, _SENSORS, _SENSORS, 250, int(battery.voltage_v * 1000),
        int(battery.current_a * 100), int(battery.remaining_percent), 0, 0, 0, 0, 0, 0,
    )  # fmt: skip


def battery_status(v, t):
    """BATTERY_STATUS: one pack, its cells (mV, unused cells UINT16_MAX)."""
    b = v.battery
    cell_mv = int(b.voltage_v / b.cells * 1000)
    voltages = [cell_mv] * b.cells + [0xFFFF] * (10 - b.cells)
    return ml.mav.MAVLink_battery_status_message(
        0, ml.mav.MAV_BATTERY_FUNCTION_ALL, ml.mav.MAV_BATTERY_TYPE_LIPO, 2500, voltages,
        int(b.current_a * 100), int(b.consumed_mah), -1, int(b.remaining_percent),
        0, ml.mav.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0], 0, 0,
    )  # fmt: skip


def extended_sys_state(v, t):
    """EXTENDED_SYS_STATE: multicopter, and the landed state (on ground, taking off, in
    air, landing) as PX4's land detector reports it."""
    m = ml.mav
    return m.MAVLink_extended_sys_state_message(m.MAV_VTOL_STATE_UNDEFINED, v.cmd.landed_state())


def home_position(v, t):
    """HOME_POSITION: where it was armed (local NED; no global origin: lat/lon 0)."""
    n, e, d = ml.enu_to_ned(v.cmd.home)
    return ml.mav.MAVLink_home_position_message(
        0, 0, 0, float(n), float(e), float(d), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, _usec(t)
    )


def attitude(v, t):
    """ATTITUDE: ZYX Euler angles of the body FRD in NED, body rates FRD."""
    roll, pitch, yaw = ml.euler_frd_ned(v.R)
    return ml.mav.MAVLink_attitude_message(_boot_ms(t), roll, pitch, yaw, *_rates_frd(v))


def attitude_quaternion(v, t):
    _, _, q = ml.state_to_messages(v.x, v.v, v.R)
    return ml.mav.MAVLink_attitude_quaternion_message(_boot_ms(t), *map(float, q), *_rates_frd(v))


def local_position_ned(v, t):
    pos, vel, _ = ml.state_to_messages(v.x, v.v, v.R)
    return ml.mav.MAVLink_local_position_ned_message(
        _boot_ms(t), *map(float, pos), *map(float, vel)
    )


def odometry(v, t):
    """ODOMETRY as PX4 streams it: pose in LOCAL_NED, velocity in BODY_FRD, covariances
    unknown (NaN first element), estimator type VIO-like (EKF2 fusing vision)."""
    x, y, z, q, vx, vy, vz, child = ml.odometry_fields(v.x, v.v, v.R)
    wx, wy, wz = _rates_frd(v)
    nan21 = [float("nan")] + [0.0] * 20
    return ml.mav.MAVLink_odometry_message(
        _usec(t), ml.FRAME_LOCAL_NED, child, x, y, z, q, vx, vy, vz, wx, wy, wz,
        nan21, nan21, 0, ml.mav.MAV_ESTIMATOR_TYPE_VIO, 100,
    )  # fmt: skip


def highres_imu(v, t):
    """HIGHRES_IMU: the specific force in FRD (m/s^2), gyro (rad/s), no field, no baro."""
    a_world = (v.R @ np.array([0.0, 0.0, v.thrust / v.vp.mass])) if v.cmd.armed else -v.gravity
    f = v.R.T @ a_world * np.array([1.0, -1.0, -1.0])
    w = _rates_frd(v)
    return ml.mav.MAVLink_highres_imu_message(
        _usec(t), *map(float, f), *map(float, w), 0.0, 0.0, 0.0, 0.0, 0.0,
        float(v.x[2]), 25.0, 0b111111 | (1 << 9), 0,
    )  # fmt: skip


def altitude(v, t):
    z = float(v.x[2])
    nan = float("nan")
    return ml.mav.MAVLink_altitude_message(_usec(t), z, nan, z, z - v.cmd.home[2], nan, z)


def estimator_status(v, t):
    """ESTIMATOR_STATUS: attitude, velocity and relative position solutions good."""
    m = ml.mav
    flags = (m.ESTIMATOR_ATTITUDE | m.ESTIMATOR_VELOCITY_HORIZ | m.ESTIMATOR_VELOCITY_VERT
             | m.ESTIMATOR_POS_HORIZ_REL | m.ESTIMATOR_POS_VERT_ABS)  # fmt: skip
    return m.MAVLink_estimator_status_message(
        _usec(t), flags, 0.1, 0.1, 0.1, 0.0, 0.0, 0.0, 0.01, 0.01
    )


def vfr_hud(v, t):
    heading = int(np.degrees(ml.yaw_ned(float(np.arctan2(v.R[1, 0], v.R[0, 0]))))) % 360
    throttle = int(round(100 * v.throttle()))
    speed = float(np.linalg.norm(v.v[:2]))
    return ml.mav.MAVLink_vfr_hud_message(
        0.0, speed, heading, throttle, float(v.x[2]), float(v.v[2])
    )


def attitude_target(v, t):
    """ATTITUDE_TARGET: the attitude and thrust the vehicle is flying to."""
    q, throttle = ml.attitude_setpoint(v.R_d, v.thrust, v.hover_force, v.hover_thrust)
    return ml.mav.MAVLink_attitude_target_message(
        _boot_ms(t), ml.ATTITUDE_IGNORE_RATES, q, 0.0, 0.0, 0.0, throttle
    )


def position_target_local_ned(v, t):
    """POSITION_TARGET_LOCAL_NED: the position target of a hold, or the offboard one."""
    target = v.position_target()
    n, e, d = ml.enu_to_ned(target)
    return ml.mav.MAVLink_position_target_local_ned_message(
        _boot_ms(t), ml.FRAME_LOCAL_NED, ml.POSITION_ONLY, float(n), float(e), float(d),
        0, 0, 0, 0, 0, 0, 0, 0,
    )  # fmt: skip


def system_time(v, t):
    return ml.mav.MAVLink_system_time_message(int(time.time() * 1e6), _boot_ms(t))


def timesync(v, t):
    """A TIMESYNC request (tc1 = 0, ts1 its clock in ns): PX4 estimates the offset to its
    partner's clock from the answers."""
    return ml.mav.MAVLink_timesync_message(0, time.monotonic_ns())


def ping(v, t):
    v.ping_seq = (v.ping_seq + 1) & 0xFFFFFFFF
    return ml.mav.MAVLink_ping_message(_usec(t), v.ping_seq, 0, 0)


def vibration(v, t):
    return ml.mav.MAVLink_vibration_message(_usec(t), 0.01, 0.01, 0.01, 0, 0, 0)


def named_value_float(v, t):
    """NAMED_VALUE_FLOAT (PX4's debug values, 10 Hz on the onboard link), carrying the
    simulator's own word on setpoint freshness, in turn: SP_AGE, the newest setpoint's age
    at arrival (ms; NaN before any), and SP_STALE, the setpoints refused as too old."""
    v.report_stale = not v.report_stale
    name, value = (b"SP_STALE", v.stale_setpoints) if v.report_stale else (
        b"SP_AGE", v.setpoint_age_ms)  # fmt: skip
    return ml.mav.MAVLink_named_value_float_message(_boot_ms(t), name, float(value))


BUILDERS = {
    "SYS_STATUS": sys_status,
    "BATTERY_STATUS": battery_status,
    "EXTENDED_SYS_STATE": extended_sys_state,
    "HOME_POSITION": home_position,
    "ATTITUDE": attitude,
    "ATTITUDE_QUATERNION": attitude_quaternion,
    "LOCAL_POSITION_NED": local_position_ned,
    "ODOMETRY": odometry,
    "HIGHRES_IMU": highres_imu,
    "ALTITUDE": altitude,
    "ESTIMATOR_STATUS": estimator_status,
    "VFR_HUD": vfr_hud,
    "ATTITUDE_TARGET": attitude_target,
    "POSITION_TARGET_LOCAL_NED": position_target_local_ned,
    "SYSTEM_TIME": system_time,
    "TIMESYNC": timesync,
    "PING": ping,
    "VIBRATION": vibration,
    "NAMED_VALUE_FLOAT": named_value_float,
}


def message_id(name: str) -> int | None:
    """The MAVLink id of a message name (None if the dialect has none)."""
    cls = getattr(ml.mav, f"MAVLink_{name.lower()}_message", None)
    return None if cls is None else cls.id


def message_name(msg_id: int) -> str | None:
    """The name of a MAVLink message id (None if unknown)."""
    cls = ml.mav.mavlink_map.get(int(msg_id))
    return None if cls is None else cls.msgname
