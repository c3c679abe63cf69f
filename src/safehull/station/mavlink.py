"""The MAVLink boundary: PX4's offboard conventions and the ENU/FLU <-> NED/FRD conversions.

Inside safehull the world is ENU and bodies are FLU; on the wire, as PX4 expects, the world
is NED and bodies FRD (:mod:`safehull.geometry` holds the conversions, used only here).

- Modes: PX4 packs its mode in ``custom_mode`` (main mode in bits 16-23, sub mode in bits
  24-31); OFFBOARD is main mode 6, POSCTL 3, AUTO 4 with sub mode LAND 6, LOITER 3.
- Setpoints: ``SET_ATTITUDE_TARGET`` (quaternion body FRD to NED, normalised collective
  thrust in [0, 1], body rates ignored) or ``SET_POSITION_TARGET_LOCAL_NED`` with
  acceleration only (or position only, for take-off and holds), at >= 2 Hz in OFFBOARD.
- State: ``LOCAL_POSITION_NED`` and ``ATTITUDE_QUATERNION``, or ``ODOMETRY`` (pose in
  MAV_FRAME_LOCAL_NED; velocity in LOCAL_NED or, as PX4 streams it, BODY_FRD).
- Link round trip: ``TIMESYNC`` (PX4 answers a request tc1 = 0 with its own time in tc1
  and the request's ts1 echoed).
"""

from __future__ import annotations

import os

import numba as nb
import numpy as np

from safehull.control.attitude import collective_thrust, desired_attitude
from safehull.geometry import (
    attitude_enu_flu_to_ned_frd,
    attitude_ned_frd_to_enu_flu,
    enu_to_ned,
    matrix_from_quat_wxyz,
    ned_to_enu,
    quat_wxyz_from_matrix,
    quat_wxyz_into,
    yaw_enu_to_ned,
)

os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 (signing) in pymavlink's mavutil
try:  # the optional extra
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common as mav
except ImportError:  # pragma: no cover - reported by require_pymavlink
    mavutil = mav = None

MAIN_MODE_POSCTL = 3
MAIN_MODE_AUTO = 4
MAIN_MODE_OFFBOARD = 6
SUB_MODE_AUTO_TAKEOFF = 2
SUB_MODE_AUTO_LOITER = 3
SUB_MODE_AUTO_LAND = 6

#: SET_ATTITUDE_TARGET: ignore the three body rates (bits 0-2).
ATTITUDE_IGNORE_RATES = 0b0000_0111
#: SET_POSITION_TARGET_LOCAL_NED type masks: bit set = field ignored.
_POS, _VEL, _ACC, _YAW, _YAW_RATE = 0b111, 0b111 << 3, 0b111 << 6, 1 << 10, 1 << 11
ACCELERATION_ONLY = _POS | _VEL | _YAW | _YAW_RATE
POSITION_ONLY = _VEL | _ACC | _YAW_RATE  # position and yaw


def require_pymavlink() -> None:
    if mav is None:
        raise ImportError("the ground station needs pymavlink: pip install 'safehull[mavlink]'")


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def px4_mode_name(custom_mode: int) -> str:
    """A readable name of a PX4 custom mode (e.g. 'AUTO.LOITER')."""
    main, sub = px4_mode_of(custom_mode)
    names = {MAIN_MODE_POSCTL: "POSCTL", MAIN_MODE_AUTO: "AUTO", MAIN_MODE_OFFBOARD: "OFFBOARD"}
    subs = {SUB_MODE_AUTO_LOITER: "LOITER", SUB_MODE_AUTO_LAND: "LAND",
            SUB_MODE_AUTO_TAKEOFF: "TAKEOFF"}  # fmt: skip
    name = names.get(main, f"main {main}")
    return f"{name}.{subs.get(sub, sub)}" if main == MAIN_MODE_AUTO else name


def px4_mode_of(custom_mode: int) -> tuple[int, int]:
    """(main mode, sub mode) of a PX4 ``custom_mode``."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def attitude_setpoint(
    R_d_enu: np.ndarray, thrust_n: float, hover_thrust_n: float, hover_thrust: float
) -> tuple[list[float], float]:
    """SET_ATTITUDE_TARGET's (q_wxyz body FRD to NED, normalised thrust) for a desired
    attitude R_d (body FLU to ENU) and a collective thrust (N).

    The normalised thrust is linear in the force through the hover calibration: at the
    hover force (m g) it is ``hover_thrust`` (PX4's MPC_THR_HOVER), clipped to [0, 1].
    """
    q = quat_wxyz_from_matrix(attitude_enu_flu_to_ned_frd(R_d_enu))
    return [float(c) for c in q], normalised_thrust(thrust_n, hover_thrust_n, hover_thrust)


def normalised_thrust(thrust_n: float, hover_thrust_n: float, hover_thrust: float) -> float:
    """The hover calibration: ``hover_thrust`` at the hover force, linear, clipped to [0, 1]."""
    return float(np.clip(thrust_n / hover_thrust_n * hover_thrust, 0.0, 1.0))


def thrust_from_setpoint(throttle: float, hover_thrust_n: float, hover_thrust: float) -> float:
    """The inverse of the hover calibration: collective thrust (N) of a normalised one."""
    return float(throttle) / hover_thrust * hover_thrust_n


def attitude_from_setpoint(q_wxyz) -> np.ndarray:
    """R_d (body FLU to ENU) of a SET_ATTITUDE_TARGET quaternion."""
    return attitude_ned_frd_to_enu_flu(matrix_from_quat_wxyz(np.asarray(q_wxyz, float)))


def state_from_messages(position_ned, velocity_ned, q_wxyz):
    """(x, v, R) in ENU / FLU from LOCAL_POSITION_NED and ATTITUDE_QUATERNION fields."""
    return (
        ned_to_enu(position_ned),
        ned_to_enu(velocity_ned),
        attitude_ned_frd_to_enu_flu(matrix_from_quat_wxyz(np.asarray(q_wxyz, float))),
    )


#: MAV_FRAME values ODOMETRY uses (MAVLink common).
FRAME_LOCAL_NED = 1
FRAME_BODY_FRD = 12
FRAME_MOCAP_NED = 14
FRAME_VISION_NED = 16
FRAME_LOCAL_FRD = 20
#: Pose frames taken as NED: LOCAL_NED, the motion-capture and vision NED frames, and
#: LOCAL_FRD (MAVSDK's mocap frame), taken as aligned with north: the lab's motion capture
#: is aligned to the vehicle's heading reference (PX4 would otherwise estimate the offset).
POSE_FRAMES = (FRAME_LOCAL_NED, FRAME_MOCAP_NED, FRAME_VISION_NED, FRAME_LOCAL_FRD)
#: Velocity frames: the pose's own (world) frames, or the body's FRD.
VELOCITY_FRAMES = (*POSE_FRAMES, FRAME_BODY_FRD)


def state_from_odometry(msg):
    """(x, v, R) in ENU / FLU from an ODOMETRY message, or None if its pose frame is not
    one of :data:`POSE_FRAMES` or its velocity frame not one of :data:`VELOCITY_FRAMES`."""
    if msg.frame_id not in POSE_FRAMES or msg.child_frame_id not in VELOCITY_FRAMES:
        return None
    R_ned = matrix_from_quat_wxyz(np.asarray(msg.q, float))
    v_ned = np.array([msg.vx, msg.vy, msg.vz], float)
    if msg.child_frame_id == FRAME_BODY_FRD:
        v_ned = R_ned @ v_ned
    return (
        ned_to_enu([msg.x, msg.y, msg.z]),
        ned_to_enu(v_ned),
        attitude_ned_frd_to_enu_flu(R_ned),
    )


def odometry_fields(x_enu, v_enu, R_enu, body_velocity: bool = True):
    """ODOMETRY's (x, y, z, q, vx, vy, vz, child_frame_id) for an ENU / FLU state, with the
    velocity in BODY_FRD (as PX4 streams it) or LOCAL_NED."""
    position, velocity, q = state_to_messages(x_enu, v_enu, R_enu)
    if body_velocity:
        velocity = attitude_enu_flu_to_ned_frd(R_enu).T @ velocity
    child = FRAME_BODY_FRD if body_velocity else FRAME_LOCAL_NED
    return (*map(float, position), [float(c) for c in q], *map(float, velocity), child)


def euler_frd_ned(R_enu: np.ndarray) -> tuple[float, float, float]:
    """ATTITUDE's (roll, pitch, yaw), rad: ZYX Euler angles of the body FRD in NED for an
    attitude R (body FLU to ENU)."""
    return _euler_zyx(attitude_enu_flu_to_ned_frd(R_enu))


def _euler_zyx(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll), rad."""
    pitch = -np.arcsin(np.clip(R[2, 0], -1.0, 1.0))
    return float(np.arctan2(R[2, 1], R[2, 2])), float(pitch), float(np.arctan2(R[1, 0], R[0, 0]))


def _from_euler_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch),
                              np.cos(yaw), np.sin(yaw))  # fmt: skip
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def vision_fields(x_enu, R_enu) -> tuple[float, ...]:
    """VISION_POSITION_ESTIMATE's (x, y, z, roll, pitch, yaw): the pose in NED with the
    FRD body's ZYX Euler angles, the frame PX4's EKF2 fuses (EKF2_EV_CTRL)."""
    n, e, d = enu_to_ned(x_enu)
    return (float(n), float(e), float(d), *_euler_zyx(attitude_enu_flu_to_ned_frd(R_enu)))


def pose_from_vision(msg) -> tuple[np.ndarray, np.ndarray]:
    """(x ENU, R body FLU to ENU) of a VISION_POSITION_ESTIMATE."""
    R_ned = _from_euler_zyx(msg.roll, msg.pitch, msg.yaw)
    return ned_to_enu([msg.x, msg.y, msg.z]), attitude_ned_frd_to_enu_flu(R_ned)


def state_to_messages(x_enu, v_enu, R_enu):
    """The inverse: (position NED, velocity NED, q_wxyz body FRD to NED)."""
    return (
        enu_to_ned(x_enu),
        enu_to_ned(v_enu),
        quat_wxyz_from_matrix(attitude_enu_flu_to_ned_frd(R_enu)),
    )


def open_link(
    endpoint: str, system_id: int, component_id: int = 1, signing_key: bytes | None = None
):
    """A pymavlink connection (``udpin:HOST:PORT`` to listen, ``udpout:HOST:PORT`` to
    send first) speaking MAVLink 2, signed with ``signing_key`` (32 bytes) if given."""
    require_pymavlink()
    link = mavutil.mavlink_connection(
        endpoint,
        source_system=system_id,
        source_component=component_id,
        dialect="common",
        autoreconnect=False,
    )
    link.mav.WIRE_PROTOCOL_VERSION = "2.0"
    if signing_key is not None:
        link.setup_signing(signing_key, sign_outgoing=True)
    return link


def yaw_ned(yaw_enu: float) -> float:
    """A setpoint's yaw (NED, from north, clockwise) for an ENU yaw."""
    return yaw_enu_to_ned(yaw_enu)


@nb.njit(cache=True, forceinline=False)
def attitude_setpoints(
    u,
    R_measured,
    mass,
    yaw,
    tilt_max,
    f_min,
    f_max,
    hover_force,
    hover_thrust,
    R_d,
    q_out,
    throttle_out,
):
    """Every vehicle's SET_ATTITUDE_TARGET (q body FRD to NED, normalised thrust) for its
    command u (N, 3), in one compiled call: R_d and the thrust of (3)-(4) (the thrust along
    the measured body z axis), then :func:`attitude_setpoint`'s frames and calibration.

    tilt_max, hover_thrust : (N,); R_d : (3, 3) scratch; q_out : (N, 4); throttle_out : (N,)
    """
    ned = np.empty((3, 3))
    for i in range(u.shape[0]):
        desired_attitude(u[i], mass, yaw, tilt_max[i], R_d)
        thrust, _ = collective_thrust(u[i], mass, R_measured[i], f_min, f_max)
        # ENU_TO_NED @ R_d @ FLU_TO_FRD: rows (y, x, -z), columns (x, -y, -z)
        for c in range(3):
            sign = 1.0 if c == 0 else -1.0
            ned[0, c] = sign * R_d[1, c]
            ned[1, c] = sign * R_d[0, c]
            ned[2, c] = -sign * R_d[2, c]
        quat_wxyz_into(ned, q_out[i])
        throttle_out[i] = min(1.0, max(0.0, thrust / hover_force * hover_thrust[i]))
