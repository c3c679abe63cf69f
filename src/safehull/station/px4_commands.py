"""The commands a simulated PX4 vehicle answers, as PX4 (v1.15) answers them.

COMMAND_LONG and COMMAND_INT go through the same table (PX4 takes both for every command
below; MAVSDK's ``goto_location``, ``do_orbit`` and ``set_home`` send COMMAND_INT). Every
command gets a COMMAND_ACK addressed to its sender (target system and component filled,
as PX4 fills them); one the vehicle does not implement is answered UNSUPPORTED.

=============================================  ==============================================
MAV_CMD_COMPONENT_ARM_DISARM                   arm (param1 = 1) / disarm, forced with 21196
MAV_CMD_DO_SET_MODE                            PX4 custom modes: POSCTL, OFFBOARD (only while
                                               setpoints stream, armed or not), AUTO.LOITER,
                                               AUTO.LAND, AUTO.TAKEOFF
MAV_CMD_NAV_LAND / MAV_CMD_NAV_TAKEOFF         AUTO.LAND / AUTO.TAKEOFF (MIS_TAKEOFF_ALT)
MAV_CMD_DO_SET_HOME                            param1 = 1: here; else refused (no global frame)
MAV_CMD_REQUEST_MESSAGE                        sends that message once (AUTOPILOT_VERSION,
                                               HOME_POSITION, FLIGHT_INFORMATION,
                                               MESSAGE_INTERVAL or any streamed one)
MAV_CMD_SET_MESSAGE_INTERVAL                   a stream's rate (-1 off, 0 default)
MAV_CMD_GET_MESSAGE_INTERVAL                   MESSAGE_INTERVAL
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES         AUTOPILOT_VERSION
MAV_CMD_DO_REPOSITION, MAV_CMD_DO_ORBIT        DENIED: they need a global position, which an
                                               indoor vehicle without a global origin lacks
=============================================  ==============================================
"""

from __future__ import annotations

import math

from safehull.station import mavlink as ml
from safehull.station.px4_telemetry import BUILDERS, message_id, message_name

#: AUTOPILOT_VERSION's flight_sw_version: major << 24 | minor << 16 | patch << 8 | type
#: (255: a release), the PX4 version this simulator follows.
PX4_VERSION = (1, 15, 4)
FLIGHT_SW_VERSION = (PX4_VERSION[0] << 24) | (PX4_VERSION[1] << 16) | (PX4_VERSION[2] << 8) | 255
#: MAV_PROTOCOL_CAPABILITY bits PX4 reports for the offboard use here.
_CAPABILITIES = 0
if ml.mav is not None:
    _m = ml.mav
    _CAPABILITIES = (
        _m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | _m.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | _m.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        | _m.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | _m.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        | _m.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    )
FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force, whatever the checks say


def autopilot_version(v):
    """AUTOPILOT_VERSION: PX4's version, the capabilities, a vendor/product and a uid per
    system id (so two simulated vehicles tell apart as two boards do)."""
    uid = 0x5AFE_0000_0000_0000 | v.system_id
    return ml.mav.MAVLink_autopilot_version_message(
        _CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
        0, 0, uid, list(uid.to_bytes(8, "little")) + [0] * 10,
    )  # fmt: skip


def flight_information(v, t):
    """FLIGHT_INFORMATION: boot time and, once armed, arming and take-off times (us)."""
    armed = int(v.cmd.armed_at * 1e6) if v.cmd.armed_at is not None else 0
    took_off = int(v.cmd.took_off_at * 1e6) if v.cmd.took_off_at is not None else 0
    return ml.mav.MAVLink_flight_information_message(
        int(t * 1000) & 0xFFFFFFFF, armed, took_off, v.flight_uuid, 0
    )


def _one_message(v, msg_id: int, t: float, param2: float):
    """The message REQUEST_MESSAGE asks for, or None if the vehicle has none."""
    m = ml.mav
    if msg_id == m.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        return autopilot_version(v)
    if msg_id == m.MAVLINK_MSG_ID_FLIGHT_INFORMATION:
        return flight_information(v, t)
    if msg_id == m.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
        name = message_name(int(param2))
        return m.MAVLink_message_interval_message(int(param2), v.streams.interval_us(name))
    name = message_name(msg_id)
    builder = BUILDERS.get(name) if name is not None else None
    return None if builder is None else builder(v, t)


def _number(p: float) -> float:
    """A command parameter: NaN (MAVLink's "unset") and infinities read as -1."""
    return float(p) if math.isfinite(p) else -1.0


def handle_command(v, msg, t: float) -> None:
    """Carry out one COMMAND_LONG or COMMAND_INT addressed to this vehicle, and ACK it."""
    m = ml.mav
    c = msg.command
    p1, p2, p3 = _number(msg.param1), _number(msg.param2), _number(msg.param3)
    result = m.MAV_RESULT_UNSUPPORTED
    if c == m.MAV_CMD_COMPONENT_ARM_DISARM:
        forced = int(round(p2)) == FORCE_MAGIC
        ok = v.cmd.arm(t) if p1 >= 0.5 else v.cmd.disarm(t, forced)
        result = m.MAV_RESULT_ACCEPTED if ok else m.MAV_RESULT_DENIED
    elif c == m.MAV_CMD_DO_SET_MODE:
        result = v.cmd.set_mode(int(p2), int(p3), t)
    elif c == m.MAV_CMD_NAV_LAND:
        result = m.MAV_RESULT_ACCEPTED if v.cmd.land(t) else m.MAV_RESULT_DENIED
    elif c == m.MAV_CMD_NAV_TAKEOFF:
        result = m.MAV_RESULT_ACCEPTED if v.cmd.takeoff(t) else m.MAV_RESULT_DENIED
    elif c == m.MAV_CMD_DO_SET_HOME:
        if p1 >= 0.5:
            v.cmd.home = v.x.copy()
            result = m.MAV_RESULT_ACCEPTED
        else:
            result = m.MAV_RESULT_DENIED
    elif c == m.MAV_CMD_REQUEST_MESSAGE:
        reply = _one_message(v, int(p1), t, p2)
        result = m.MAV_RESULT_ACCEPTED if reply is not None else m.MAV_RESULT_DENIED
        v.ack(msg, c, result)
        if reply is not None:
            v.send(reply)
        return
    elif c == m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        v.ack(msg, c, m.MAV_RESULT_ACCEPTED)
        v.send(autopilot_version(v))
        return
    elif c == m.MAV_CMD_SET_MESSAGE_INTERVAL:
        name = message_name(int(p1))
        if name not in BUILDERS:  # unknown, not streamed, or HEARTBEAT (kept at 1 Hz)
            result = m.MAV_RESULT_DENIED
        else:
            v.streams.set_interval(name, p2, t)
            result = m.MAV_RESULT_ACCEPTED
    elif c == m.MAV_CMD_GET_MESSAGE_INTERVAL:
        name = message_name(int(p1))
        v.ack(msg, c, m.MAV_RESULT_ACCEPTED)
        v.send(m.MAVLink_message_interval_message(int(p1), v.streams.interval_us(name)))
        return
    elif c in (m.MAV_CMD_DO_REPOSITION, m.MAV_CMD_DO_ORBIT):
        v.event(t, "no global position: command refused")
        result = m.MAV_RESULT_DENIED
    v.ack(msg, c, result)


__all__ = ["FLIGHT_SW_VERSION", "PX4_VERSION", "handle_command", "message_id"]
